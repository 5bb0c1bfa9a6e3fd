"""Throughput of the plume-tracing env and of its plume core, with peak memory.

Measures, for scenario ``paper`` (``P`` plumes x ``K`` vehicles per plume, ``B = P*K`` vehicles):

* ``env``: agent-steps/s through the full TorchRL env (``env.step_and_maybe_reset`` in a loop, so partial resets are
  included), with a cheap "head upflow" policy ``action = atan2(-flow_y, -flow_x)``;
* ``env+tf``: the same through ``plume_rl.transforms.standard_transforms(env)`` (``n/a`` if that does not import);
* ``core``: filament-steps/s of ``env.model.step`` alone on ``P`` plumes, counting every ring slot
  (``capacity * P`` per step); the share of active slots is printed alongside;
* ``rss``: peak resident memory growth (MiB) of the worker process over building the env and running it.

Every configuration runs in its own subprocess (clean peak RSS, no shared caches), warms up, then times ``--repeats``
repeats and reports medians. Example::

    python benchmarks/env_throughput.py                          # default table, ~3 min on 2 cores
    python benchmarks/env_throughput.py --configs 64x16,1024x1 --repeats 7
    python benchmarks/env_throughput.py --compile --fast-noise   # FilamentPlume(compile=True, fast_noise=True)
    python benchmarks/env_throughput.py --check                  # compiled vs eager kernels agree
    python benchmarks/env_throughput.py --device cuda --configs 1024x1,256x64 --core 1024,16384   # on a GPU

Every random draw comes from the env's / the benchmark's seeded ``torch.Generator``; timings on a shared 2-core
machine vary by +-10-30% between runs, so compare medians of runs made back to back.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from typing import Any

DEFAULT_CONFIGS = "1x1,64x1,4x16,1024x1,64x16"
DEFAULT_CORE = "1,64,256,1024"

#: Issue 13's targets: (kind, P x K or plumes, device type, figure, target), checked when that figure was measured.
TARGETS = [
    ("env_tf", (1024, 1), "cpu", "env+tf agent-steps/s, 1024 x 1 (K = 1, the paper's setup)", 100e3),
    ("env_tf", (256, 64), "cpu", "env+tf agent-steps/s, 256 x 64 (16,384 vehicles)", 1e6),
    ("live", 1024, "cpu", "live filament-steps/s, 1024 plumes", 200e6),
    ("env_tf", (1024, 1), "cuda", "env+tf agent-steps/s, 1024 x 1 on a GPU", 10e6),
    ("env_tf", (256, 64), "cuda", "env+tf agent-steps/s, 256 x 64 on a GPU (large K)", 50e6),
]


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _policy(td: Any) -> Any:
    import torch

    flow = td.get("flow", None)
    if flow is None:  # a transform stack that hides the raw flow: hold a fixed heading
        return torch.zeros(td.batch_size[0], 1, device=td.device)
    return torch.atan2(-flow[..., 1:2], -flow[..., 0:1])


def _make(plumes: int, k: int, spec: dict[str, Any], transforms: bool) -> Any:
    import plume_rl

    env = plume_rl.make_env(
        "paper",
        num_envs=plumes * k,
        seed=0,
        device=spec.get("device", "cpu"),
        vehicles_per_plume=k,
        episodes_per_plume=spec.get("episodes_per_plume", 1),
        **({"max_steps": spec["max_steps"]} if spec.get("max_steps") else {}),
    )
    _configure(env.model, spec)
    if transforms:
        from plume_rl.transforms import standard_transforms

        env = standard_transforms(env)
    return env


def _configure(model: Any, spec: dict[str, Any]) -> None:
    """Applies ``--compile`` / ``--fast-noise`` to the plume model (options of ``FilamentPlume``)."""
    if spec["compile"]:
        if not hasattr(model, "set_compile"):
            raise SystemExit("this plume model has no compiled path")
        model.set_compile(True)
    if spec["fast_noise"]:
        if not hasattr(model, "fast_noise"):
            raise SystemExit("this plume model has no fast_noise option")
        model.fast_noise = True
    if spec.get("fused"):
        from plume_rl.physics import fused

        if not fused.AVAILABLE or not hasattr(model, "fused"):
            raise SystemExit("the fused kernels need numba (pip install 'plume-rl[fast]')")
        model.fused = True


def _warmup_steps(env: Any) -> int:
    """Steps before timing: 3, or, with a spare-plume pool (K = 1), until the pool has grown to the reset rate.

    The pool starts at ``P`` spares and grows as episodes end (``PlumeTracingEnv._replace_plumes``); until it
    matches the reset rate, missing plumes are spun up on the spot, which a long training run no longer pays.
    Five spin-ups' worth of steps settles it on ``paper``.
    """
    base = getattr(env, "base_env", env)
    if getattr(base, "max_spare_plumes", 0) == 0:
        return 3
    return 3 + int(5 * base.model.spin_up_time / base.scenario.dt)


def _sync(device: Any) -> None:
    """Waits for the device's queued kernels (a no-op on the CPU), so that a timer sees the work done."""
    import torch

    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def _time_env(env: Any, steps: int | None, repeats: int, budget_s: float) -> tuple[list[float], int, float, float]:
    """Agent-steps/s of ``repeats`` timed runs of ``steps`` env steps (chosen from ``budget_s`` if ``None``).

    Also returns the warm-up time (the first reset and :func:`_warmup_steps` steps: where the compiled kernels get
    compiled, and the spare-plume pool grows to the reset rate) and the mean length (steps) of the episodes that
    ended in the timed runs.
    """
    import torch

    b = env.batch_size[0]
    t0 = time.perf_counter()
    td = env.reset()
    ended = []

    def run(n: int) -> float:
        nonlocal td
        _sync(env.device)
        t0 = time.perf_counter()
        for _ in range(n):
            td["action"] = _policy(td)
            out, td = env.step_and_maybe_reset(td)
            done = out.get(("next", "done")).reshape(-1)
            ended.append((done.sum(), out.get(("next", "vehicle", "steps")).reshape(-1)[done].sum()))
        _sync(env.device)
        return time.perf_counter() - t0

    with torch.inference_mode():
        run(_warmup_steps(env))  # warm-up (first calls, lazy compilation, the spare pool)
        warm = time.perf_counter() - t0
        if steps is None:
            per = run(5) / 5
            steps = max(5, min(400, int(budget_s / max(per, 1e-6))))
        ended.clear()
        rates = [b * steps / run(steps) for _ in range(repeats)]
    episodes, lengths = (int(sum(int(e[i]) for e in ended)) for i in (0, 1))
    return rates, steps, warm, lengths / max(episodes, 1)


def _time_core(env: Any, plumes: int, steps: int | None, repeats: int, budget_s: float) -> dict[str, Any]:
    """Filament-steps/s of the plume model's ``step`` on ``plumes`` plumes (every ring slot counted)."""
    import torch

    model, dt, dev = env.model, env.scenario.dt, env.device
    gen = torch.Generator(device=dev).manual_seed(1)
    src = torch.rand(plumes, 2, generator=gen, device=dev) * 20 + torch.tensor([20.0, 40.0], device=dev)
    t0 = time.perf_counter()
    with torch.inference_mode():
        state = model.reset(plumes, dt=dt, generator=gen, device=dev, source=src, spin_up=True)
        cap = model.capacity

        def run(n: int) -> float:
            nonlocal state
            _sync(dev)
            t0 = time.perf_counter()
            for _ in range(n):
                state = model.step(state, dt, generator=gen)
            _sync(dev)
            return time.perf_counter() - t0

        run(3)
        warm = time.perf_counter() - t0
        if steps is None:
            per = run(3) / 3
            steps = max(5, min(400, int(budget_s / max(per, 1e-6))))
        rates = [cap * plumes * steps / run(steps) for _ in range(repeats)]
        active = float(state["active"].float().mean())
    return {"rates": rates, "steps": steps, "active": active, "capacity": cap, "warm_s": warm}


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    """Runs one configuration in this process and returns its raw figures."""
    import torch

    torch.set_num_threads(spec["threads"])
    rss0 = _rss_mib()
    out: dict[str, Any] = {"spec": spec}
    p, k = spec["plumes"], spec["k"]
    if spec["kind"] == "env_tf":  # the transformed env alone (benchmarks/scaling.py), with its episode length
        t0 = time.perf_counter()
        envt = _make(p, k, spec, transforms=True)
        out["build_s"] = time.perf_counter() - t0
        timed = _time_env(envt, spec["steps"], spec["repeats"], spec["budget_s"])
        out["env_tf"], out["env_steps"], out["warm_s"], out["episode_steps"] = timed
    elif spec["kind"] == "env":
        t0 = time.perf_counter()
        env = _make(p, k, spec, transforms=False)
        out["build_s"] = time.perf_counter() - t0
        timed = _time_env(env, spec["steps"], spec["repeats"], spec["budget_s"])
        out["env"], out["env_steps"], out["warm_s"] = timed[:3]
        try:
            import plume_rl.transforms as tfm

            has_tf = hasattr(tfm, "standard_transforms")
        except Exception:  # noqa: BLE001 - being written elsewhere; any import failure means n/a
            has_tf = False
        if has_tf:
            try:
                envt = _make(p, k, spec, transforms=True)
                out["env_tf"], _, _, _ = _time_env(envt, spec["steps"], spec["repeats"], spec["budget_s"])
            except Exception as e:  # noqa: BLE001
                out["env_tf_error"] = f"{type(e).__name__}: {e}"
    else:
        env = _make(1, 1, spec, transforms=False)
        out["core"] = _time_core(env, p, spec["steps"], spec["repeats"], spec["budget_s"])
    out["rss_mib"] = _peak_rss_mib() - rss0
    return out


def _run_worker(spec: dict[str, Any]) -> dict[str, Any]:
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", json.dumps(spec)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        return {"spec": spec, "error": res.stderr.strip().splitlines()[-1] if res.stderr.strip() else "failed"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def _fmt_rate(rates: list[float] | None) -> str:
    if not rates:
        return "n/a"
    m = statistics.median(rates)
    if m >= 1e6:
        return f"{m / 1e6:.2f} M"
    return f"{m / 1e3:.1f} k" if m >= 1e3 else f"{m:.0f}"


def check() -> None:
    """Compiled vs eager plume kernels (and the fast-noise stream) agree to float round-off: prints the errors."""
    import torch

    import plume_rl

    base = plume_rl.make_env("paper", num_envs=1, seed=0).model
    from plume_rl.physics import FilamentPlume

    fails = 0
    for fast in (False, True):
        for b in (64, 40):
            eager = FilamentPlume(base.flow, base.params, base.region, spin_up=30.0, fast_noise=fast)
            comp = FilamentPlume(base.flow, base.params, base.region, spin_up=30.0, fast_noise=fast, compile=True)
            ge, gc = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
            src = torch.rand(b, 2, generator=torch.Generator().manual_seed(2)) * 20 + torch.tensor([20.0, 40.0])
            cpu = torch.device("cpu")
            se = eager.reset(b, dt=1.0, generator=ge, device=cpu, source=src)
            sc = comp.reset(b, dt=1.0, generator=gc, device=cpu, source=src)
            for _ in range(30):
                se, sc = eager.step(se, 1.0, generator=ge), comp.step(sc, 1.0, generator=gc)
            pts = torch.rand(b, 16, 2, generator=torch.Generator().manual_seed(3)) * 100
            d_pos = (se["pos"] - sc["pos"])[se["active"]].abs().max().item()
            d_c = (eager.concentration(se, pts) - comp.concentration(sc, pts)).abs().max().item()
            d_uv = (se["flow"]["uv"] - sc["flow"]["uv"]).abs().max().item()
            same = torch.equal(se["active"], sc["active"]) and torch.equal(se["age"], sc["age"])
            ok = same and d_pos < 1e-3 and d_c < 1e-4 and d_uv < 1e-5
            fails += not ok
            print(
                f"fast_noise={fast!s:5} B={b}: 30 spin-up + 30 steps, max |pos| diff {d_pos:.1e} m, |uv| {d_uv:.1e}, "
                f"|concentration| {d_c:.1e}, active/age identical {same}: {'ok' if ok else 'FAIL'}"
            )
        # The culled concentration (blocks out of reach skipped) against the dense sum of every filament.
        from plume_rl.physics import gaussian_concentration

        pts = sc["source"].unsqueeze(1) + torch.randn(b, 16, 2, generator=torch.Generator().manual_seed(4)) * 15
        dense = gaussian_concentration(pts, sc["pos"], comp.variance(sc), sc["active"].float() * comp.params.amount)
        d = (dense - comp.concentration(sc, pts)).abs().max().item()
        ok = d < 1e-5 * max(1.0, dense.abs().max().item())
        fails += not ok
        print(
            f"culled vs dense concentration (max {dense.max().item():.2f}): max |diff| {d:.1e}: "
            f"{'ok' if ok else 'FAIL'}"
        )
    if fails:
        raise SystemExit(f"{fails} check(s) failed")


def main(argv: list[str] | None = None) -> None:
    """Parses the arguments, runs every configuration in a subprocess and prints the table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", default=DEFAULT_CONFIGS, help="env configurations PxK (plumes x vehicles/plume)")
    ap.add_argument("--core", default=DEFAULT_CORE, help="plume counts for the plume-core benchmark ('' to skip)")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats per figure (median reported)")
    ap.add_argument("--steps", type=int, default=None, help="steps per repeat (default: from --budget)")
    ap.add_argument("--budget", type=float, default=1.0, help="seconds per repeat when --steps is not given")
    ap.add_argument("--threads", type=int, default=torch_threads_default(), help="torch intra-op threads")
    ap.add_argument("--compile", action="store_true", help="FilamentPlume compile=True (torch.compile'd kernels)")
    ap.add_argument("--fast-noise", action="store_true", help="FilamentPlume fast_noise=True (active-only draws)")
    ap.add_argument("--fused", action="store_true", help="FilamentPlume fused=True (the Numba loops)")
    ap.add_argument("--episodes-per-plume", type=int, default=1, help="the scenario's episodes_per_plume")
    ap.add_argument("--device", default="cpu", help="torch device of the env and the plume core (cpu, cuda, cuda:1)")
    ap.add_argument("--check", action="store_true", help="only check compiled vs eager results and exit")
    ap.add_argument("--json", default=None, help="also write the raw results to this file")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.worker is not None:
        print(json.dumps(worker(json.loads(args.worker))))
        return

    base = {
        "repeats": args.repeats,
        "steps": args.steps,
        "budget_s": args.budget,
        "threads": args.threads,
        "compile": args.compile,
        "fast_noise": args.fast_noise,
        "fused": args.fused,
        "episodes_per_plume": args.episodes_per_plume,
        "device": args.device,
    }
    if args.check:
        check()
        return
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise SystemExit(f"--device {args.device}: torch sees no CUDA device on this machine")
    t_start = time.perf_counter()
    results = []
    print(
        f"scenario paper, device {args.device}, {args.threads} threads, compile={args.compile}, "
        f"fast_noise={args.fast_noise}, fused={args.fused}, episodes_per_plume={args.episodes_per_plume}, "
        f"medians of {args.repeats} repeats"
    )
    print()
    hdr = (
        f"{'P x K':>9} {'vehicles':>8} {'env agent-steps/s':>18} {'env+tf agent-steps/s':>21} {'peak RSS':>9} "
        f"{'build+warm-up':>14}"
    )
    print(hdr)
    print("-" * len(hdr))
    for cfg in [c for c in args.configs.split(",") if c]:
        p, k = (int(v) for v in cfg.lower().split("x"))
        r = _run_worker({**base, "kind": "env", "plumes": p, "k": k})
        results.append(r)
        if "error" in r:
            print(f"{cfg:>9} {p * k:>8}  error: {r['error']}")
            continue
        tf = _fmt_rate(r.get("env_tf")) if "env_tf_error" not in r else "error"
        bw = f"{r['build_s']:.1f}+{r['warm_s']:.1f} s"
        print(f"{cfg:>9} {p * k:>8} {_fmt_rate(r['env']):>18} {tf:>21} {r['rss_mib']:>5.0f} MiB {bw:>14}", flush=True)
        if "env_tf_error" in r:
            print(f"          transforms: {r['env_tf_error']}")
    if args.core:
        print()
        hdr = (
            f"{'plumes':>9} {'slots':>8} {'core filament-steps/s':>22} {'live filament-steps/s':>22} {'ms/step':>8} "
            f"{'active':>7} {'peak RSS':>9} {'warm-up':>8}"
        )
        print(hdr)
        print("-" * len(hdr))
        for s in [c for c in args.core.split(",") if c]:
            p = int(s)
            r = _run_worker({**base, "kind": "core", "plumes": p, "k": 1})
            results.append(r)
            if "error" in r:
                print(f"{p:>9}  error: {r['error']}")
                continue
            c = r["core"]
            slots = c["capacity"] * p
            ms = slots / statistics.median(c["rates"]) * 1e3
            print(
                f"{p:>9} {slots:>8} {_fmt_rate(c['rates']):>22} {_fmt_rate([r * c['active'] for r in c['rates']]):>22} "
                f"{ms:>8.2f} {c['active']:>6.0%} "
                f"{r['rss_mib']:>5.0f} MiB {c['warm_s']:>6.1f} s",
                flush=True,
            )
    print()
    print(
        "(core: every ring slot counted, capacity x plumes per step; live: the slots holding a filament ('active'); "
        "build = make_env; warm-up = first reset (plume spin-up) + 3 steps (K = 1: + 5 spin-ups, until the spare pool "
        "matches the reset rate), incl. any compilation; "
        f"total wall time {time.perf_counter() - t_start:.0f} s)"
    )
    _print_targets(results, args.device)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


def _print_targets(results: list[dict[str, Any]], device: str) -> None:
    """Prints every measured figure that issue 13 sets a target for, against its target."""
    dev = device.split(":")[0]
    lines = []
    for kind, where, target_dev, name, target in TARGETS:
        if target_dev != dev:
            continue
        for r in results:
            s = r["spec"]
            if "error" in r:
                continue
            if kind == "env_tf" and s["kind"] == "env" and (s["plumes"], s["k"]) == where and r.get("env_tf"):
                value = statistics.median(r["env_tf"])
            elif kind == "live" and s["kind"] == "core" and s["plumes"] == where:
                value = statistics.median(r["core"]["rates"]) * r["core"]["active"]
            else:
                continue
            verdict = "met" if value >= target else f"missed ({value / target:.1%} of it)"
            lines.append(f"  {name}: {_fmt_rate([value])} against >= {_fmt_rate([target])}: {verdict}")
    if lines:
        print("\nissue 13 targets:")
        print("\n".join(lines))


def torch_threads_default() -> int:
    """torch's default intra-op thread count (the number of cores), without importing torch here."""
    return max(1, len(os.sched_getaffinity(0))) if hasattr(os, "sched_getaffinity") else max(1, os.cpu_count() or 1)


if __name__ == "__main__":
    main()
