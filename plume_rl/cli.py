"""The ``plume-rl`` command.

``plume-rl run`` rolls out a baseline policy on a scenario and prints the episode outcomes; ``plume-rl evaluate``
runs the evaluation protocol (fixed episodes, Table I's metrics) for one or more policies and writes their reports;
``plume-rl scenarios`` lists the built-in scenarios; ``plume-rl record POLICY --out FILE.rrd`` records episodes for
the rerun viewer and ``plume-rl record --out FILE.npz`` writes the simulator's plume to a recorded-plume file;
``plume-rl view FILE.rrd`` opens a recording in the rerun viewer; ``plume-rl sweep`` trains many seeds and grid
values on Ray Tune and ``plume-rl aggregate`` reports over run folders (:mod:`plume_rl.scaleout.cli`).

Each subcommand is one ``_add_<name>(sub)`` function that adds its parser and sets ``func``; :func:`build_parser`
calls them in turn. Errors a user can fix (``ValueError``, ``FileNotFoundError``, ``FileExistsError``) end the
command with exit code 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["main"]


def _run(args: argparse.Namespace) -> int:
    from plume_rl import make_env
    from plume_rl.evaluation import run_episodes, summarize
    from plume_rl.policies import RandomHeadingPolicy, UpflowPolicy

    env = make_env(args.scenario, args.num_envs, seed=args.seed)
    policy = UpflowPolicy() if args.policy == "upflow" else RandomHeadingPolicy(seed=args.seed)
    sc = env.scenario
    print(
        f"scenario '{sc.name}': {sc.description}\n"
        f"policy '{args.policy}', {args.episodes} episodes on {env.batch_size[0]} parallel vehicles, seed {args.seed}"
    )
    start = time.perf_counter()
    records = run_episodes(env, policy, args.episodes)
    elapsed = time.perf_counter() - start
    s = summarize(records)
    print(f"\n{'outcome':<10}{'episodes':>10}{'fraction':>10}")
    for o in ("found", "lost", "out", "timeout"):
        print(f"{o:<10}{round(s[f'frac_{o}'] * s['episodes']):>10d}{s[f'frac_{o}']:>10.1%}")
    print(
        f"\nsuccess rate {s['success_rate']:.1%}, mean steps {s['mean_steps']:.1f} "
        f"(found: {s['mean_steps_found']:.1f}), mean return {s['mean_reward']:.1f}"
    )
    print(f"{sum(r.steps for r in records)} episode steps in {elapsed:.1f} s")
    return 0


def _scenarios(args: argparse.Namespace) -> int:
    from plume_rl import available_scenarios, load_scenario

    for name in available_scenarios():
        print(f"{name:<10}{load_scenario(name).description}")
    return 0


def _record(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix == ".npz":  # the simulated plume as a recorded-plume file
        if args.policy is not None or args.episodes is not None:
            raise ValueError("--out FILE.npz records the plume alone: give no POLICY and no --episodes")
        from plume_rl.record import record_plume

        steps = 300 if args.steps is None else args.steps
        grid = (101, 101) if args.grid is None else tuple(args.grid)
        path = record_plume(
            args.scenario, steps=steps, grid=grid, seed=args.seed, path=out, **_parse_overrides(args.set)
        )
        print(f"wrote {path}")
        return 0
    if out.suffix != ".rrd":
        raise ValueError(f"--out must end in .rrd (episodes for rerun) or .npz (the plume), got '{out}'")
    if args.steps is not None:
        raise ValueError("--steps applies to --out FILE.npz; episodes run until they end")
    from plume_rl.viz.rerun_log import record_episodes

    summary = record_episodes(
        args.policy or "dp",
        args.scenario,
        out=out,
        episodes=10 if args.episodes is None else args.episodes,
        seed=args.seed,
        overrides=_parse_overrides(args.set),
        flow_grid=(12, 12) if args.grid is None else tuple(args.grid),
    )
    outcomes = ", ".join(f"{o} ({k} steps)" for o, k in summary.episodes)
    print(f"wrote {summary.path}: {len(summary.episodes)} episodes of '{summary.policy}': {outcomes}")
    print(f"open it with: plume-rl view {summary.path}")
    return 0


def _view(args: argparse.Namespace) -> int:
    import shutil
    import subprocess

    path = Path(args.file)
    if path.suffix != ".rrd":
        raise ValueError(f"'{path}' is not a rerun recording (.rrd)")
    if not path.is_file():
        raise FileNotFoundError(f"no recording '{path}'")
    viewer = Path(sys.executable).with_name("rerun")
    exe = str(viewer) if viewer.is_file() else shutil.which("rerun")
    if exe is None:
        raise FileNotFoundError("the rerun viewer ('rerun', from rerun-sdk) is not on PATH")
    cmd = [exe, str(path)]
    if args.print_command:
        print(" ".join(cmd))
        return 0
    return subprocess.call(cmd)


def _parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` items as nested scenario overrides."""
    from plume_rl.config import parse_overrides

    return parse_overrides(list(items), what="--set")


def _check_device(name: str) -> None:
    """Raises ``ValueError`` unless ``name`` is a torch device this machine has."""
    import torch

    try:
        dev = torch.device(name)
    except RuntimeError as e:
        raise ValueError(f"--device {name!r} is not a torch device ({e})") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {name!r}: CUDA is not available on this machine")


def _unique_names(names: Sequence[str]) -> list[str]:
    """Names made distinct by appending ``-2``, ``-3``, ... to repeats."""
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}-{seen[n]}")
    return out


def _rerun_files(rerun: str | None, episodes: int, names: Sequence[str]) -> list[Path | None]:
    """The ``evaluate --rerun`` file of each policy (``FILE-<policy>.rrd`` for several), checked; ``None``: none."""
    if rerun is None:
        return [None] * len(names)
    from plume_rl.files import safe_name
    from plume_rl.viz.rerun_log import check_rrd_path

    if episodes < 1:
        raise ValueError(f"--rerun-episodes must be >= 1, got {episodes}")
    base = check_rrd_path(rerun)
    if len(names) == 1:
        return [base]
    return [check_rrd_path(base.with_name(f"{base.stem}-{safe_name(n, 'policy')}.rrd")) for n in names]


def _evaluate(args: argparse.Namespace) -> int:
    from plume_rl import load_scenario
    from plume_rl.evaluation import (
        convergence_from_log,
        default_out_dir,
        evaluation_seed,
        markdown_table,
        prepare_evaluation,
        write_report,
    )
    from plume_rl.files import safe_name
    from plume_rl.policies.registry import resolve_policy

    # Everything is checked, and every env and policy built, before the first episode runs.
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.num_envs < 1:
        raise ValueError(f"--num-envs must be >= 1, got {args.num_envs}")
    try:
        evaluation_seed(args.seed, 0)
    except ValueError:
        raise ValueError(f"--seed must be in [0, {1 << 20}), got {args.seed}") from None
    _check_device(args.device)
    overrides = _parse_overrides(args.set)
    sc = load_scenario(args.scenario, **overrides)
    if args.num_envs % sc.vehicles_per_plume:
        raise ValueError(
            f"--num-envs {args.num_envs} must be a multiple of the scenario's vehicles_per_plume "
            f"({sc.vehicles_per_plume})"
        )
    specs = [resolve_policy(p, seed=args.seed) for p in args.policies]
    names = _unique_names([s.name for s in specs])
    specs = [dataclasses.replace(s, name=n) for s, n in zip(specs, names, strict=True)]
    if args.out is not None:
        out = Path(args.out)
        if out.exists():
            raise FileExistsError(f"--out {out} exists; give a new folder (reports are never overwritten)")
        dirs = [out] if len(specs) == 1 else [out / safe_name(n, "policy") for n in names]
    else:
        dirs = [default_out_dir(n, sc.name, args.seed) for n in names]
    convergence: list[int | None] = []
    for s in specs:
        log = s.source.parent / "episodes.csv" if s.source is not None else None
        c = None
        if log is not None and log.is_file():
            try:
                c = convergence_from_log(log)
            except ValueError as e:
                print(f"plume-rl: warning: no convergent episode for '{s.name}': {e}", file=sys.stderr)
        convergence.append(c)
    rerun_files = _rerun_files(args.rerun, args.rerun_episodes, names)
    prepared = [
        prepare_evaluation(
            s,
            args.scenario,
            episodes=args.episodes,
            seed=args.seed,
            num_envs=args.num_envs,
            device=args.device,
            overrides=overrides,
        )
        for s in specs
    ]

    reports = []
    for prep, d, c, rrd in zip(prepared, dirs, convergence, rerun_files, strict=True):
        if rrd is None:
            report = prep.run(progress=args.progress)
        else:
            from plume_rl.viz.rerun_log import rrd_file

            with rrd_file(rrd, episodes=min(args.rerun_episodes, args.num_envs)) as logger:
                report = prep.run(progress=args.progress, observer=logger)
            print(f"{report.policy}: wrote {rrd} (the first {logger.episodes} episodes)", file=sys.stderr)
        report = dataclasses.replace(report, convergent_episode=c)
        write_report(report, d)
        s = report.summary
        print(
            f"{report.policy}: {report.episodes} episodes in {report.wall_time_s:.1f} s, "
            f"success {s['success_rate']:.1%}; wrote {d}",
            file=sys.stderr,
        )
        reports.append(report)
    table = markdown_table(reports)
    if args.out is not None and len(reports) > 1:
        (Path(args.out) / "table.md").write_text(table)
    print(
        f"Scenario '{sc.name}', evaluation seed {args.seed}, {args.episodes} episodes "
        f"({args.num_envs} parallel vehicles)\n"
    )
    print(table, end="")
    return 0


def _demos(args: argparse.Namespace) -> int:
    from plume_rl.demos import collect_demonstrations
    from plume_rl.evaluation import check_training_seed
    from plume_rl.policies.registry import resolve_policy

    check_training_seed(args.seed)  # demonstrations are training data: never on evaluation episodes
    spec = resolve_policy(args.expert, seed=args.seed)
    info = collect_demonstrations(
        spec.build,
        args.scenario,
        args.out,
        episodes=args.episodes,
        seed=args.seed,
        num_envs=args.num_envs,
        history=args.history,
        only_successful=args.only_successful,
        overrides=_parse_overrides(args.set),
        expert_name=spec.name,
        progress=args.progress,
    )
    print(
        f"wrote {info.path}: {info.episodes} episodes ({info.steps} transitions, "
        f"ids {info.id_range[0]}..{info.id_range[1]}) of {info.episodes_run} run by '{spec.name}', "
        f"success rate {info.success_rate:.1%}"
    )
    return 0


def _add_demos(sub: argparse._SubParsersAction) -> None:
    from plume_rl.policies.registry import POLICY_NAMES

    de = sub.add_parser(
        "demos",
        help="roll out an expert and write its episodes into replay-buffer storage (docs/demonstrations.md)",
    )
    de.add_argument("expert", nargs="?", default="dp", help=f"policy: {', '.join(POLICY_NAMES)} or a policy file")
    de.add_argument("--scenario", default="paper", help="built-in name or YAML path (default: paper)")
    de.add_argument("--episodes", type=int, default=200)
    de.add_argument("--seed", type=int, default=0, help="training-side seed (< 2**40)")
    de.add_argument("--num-envs", type=int, default=64)
    de.add_argument("--history", type=int, default=0, help="(o, a) pairs in the history entry (0: none)")
    de.add_argument("--only-successful", action="store_true", help="keep only episodes that found the source")
    de.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario value")
    de.add_argument("--out", required=True, help="destination folder (must not exist)")
    de.add_argument("--progress", action="store_true")
    de.set_defaults(func=_demos)


def _train(args: argparse.Namespace) -> int:
    from plume_rl.training.runner import RERUN_FILE, train

    recipe, overrides = args.recipe, list(args.overrides)
    if recipe is not None and "=" in recipe:  # `plume-rl train key=value ...`: the default recipe with overrides
        recipe, overrides = None, [recipe, *overrides]
    episodes = args.rerun_episodes if args.rerun else 0
    run_dir, summary = train(recipe, overrides, resume=args.resume, root=args.root, rerun_episodes=episodes)
    print(f"run {run_dir}: success rate {summary['success_rate']:.1%}, mean steps {summary['mean_steps']:.1f}")
    t = summary.get("training") or {}
    if t:
        fps = f", {t['frames_per_s']:.0f} frames/s in the training loop" if t.get("frames_per_s") else ""
        print(f"trained {t['frames']} frames in {t['wall_s'] / 60:.1f} min{fps}; stopped by {t['stopped_by']}")
        if t["stopped_by"] == "time cap":
            print("the safety cap (collector.time_budget_min) ended the run before its frame budget", file=sys.stderr)
    if episodes:
        print(f"recorded {episodes} episodes of the final policy: plume-rl view {run_dir / RERUN_FILE}")
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    from plume_rl.training.recipe import available_recipes

    tr = sub.add_parser(
        "train",
        help="train a recipe (recipes/*.yaml) in a new run folder, or resume a run",
        description="Trains RECIPE (default lstm_ddpg_supervised) with KEY=VALUE overrides, e.g. "
        "'plume-rl train lstm_ddpg optim.lr_actor=3e-4 collector.total_frames=50000'.",
    )
    tr.add_argument("recipe", nargs="?", default=None, help=f"one of {', '.join(available_recipes())}, or a YAML path")
    tr.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="recipe values to replace")
    tr.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue a run from its last checkpoint")
    tr.add_argument("--root", default="runs/train", help="where new run folders go (default: runs/train)")
    tr.add_argument(
        "--rerun", action="store_true", help="after training, record episodes of the policy to RUN_DIR/episodes.rrd"
    )
    tr.add_argument("--rerun-episodes", type=int, default=4, help="episodes in that recording (default: 4)")
    tr.set_defaults(func=_train)


def _reproduce(args: argparse.Namespace) -> int:
    from plume_rl.training.reproduce import reproduce

    run = {"seeds": tuple(args.seeds), "out": args.out, "scenario": args.scenario, "jobs": args.jobs}
    folder, table = reproduce(args.profile, **run, address=args.address)
    print(table, end="")
    print(f"wrote {folder}", file=sys.stderr)
    return 0


def _add_reproduce(sub: argparse._SubParsersAction) -> None:
    from plume_rl.training.reproduce import PROFILES

    rp = sub.add_parser(
        "reproduce",
        help="train and evaluate every method of Table I and print it beside the paper's numbers",
    )
    rp.add_argument(
        "--profile",
        default="quick",
        choices=sorted(PROFILES),
        help="budget (quick: 100k frames per recipe and seed, 200 test episodes; full: each recipe's own frame "
        "budget, 1,000 test episodes)",
    )
    rp.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds (mean ± std over them)")
    rp.add_argument("--scenario", default="paper")
    rp.add_argument("--out", default=None, help="report folder (must not exist); default runs/reproduce/<profile>")
    rp.add_argument("--jobs", type=int, default=1, help="trainings side by side, the cores shared among them")
    rp.add_argument("--address", default=None, help="run the trainings on a Ray cluster (auto, HOST:PORT, ray://...)")
    rp.set_defaults(func=_reproduce)


def _add_run(sub: argparse._SubParsersAction) -> None:
    run = sub.add_parser("run", help="roll out a baseline policy and print the episode outcomes")
    run.add_argument("--scenario", default="paper", help="built-in name or YAML path (default: paper)")
    run.add_argument("--policy", choices=["upflow", "random"], default="upflow")
    run.add_argument("--episodes", type=int, default=200)
    run.add_argument("--num-envs", type=int, default=64, help="parallel vehicles")
    run.add_argument("--seed", type=int, default=0)
    run.set_defaults(func=_run)


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    from plume_rl.policies.registry import POLICY_FILE, POLICY_NAMES

    ev = sub.add_parser(
        "evaluate",
        help="evaluate policies on fixed episodes and print Table I's metrics side by side",
        description="Evaluates each POLICY on the same fixed episodes (see docs/evaluation.md), prints a Markdown "
        "table with one column per policy, and writes summary.json and episodes.csv per policy.",
    )
    ev.add_argument(
        "policies",
        nargs="+",
        metavar="POLICY",
        help=f"a built-in policy ({', '.join(POLICY_NAMES)}), a policy file, or a run folder with {POLICY_FILE}",
    )
    ev.add_argument("--scenario", default="paper", help="built-in name or YAML path (default: paper)")
    ev.add_argument("--episodes", type=int, default=1000, help="episodes per policy (default: 1000)")
    ev.add_argument("--seed", type=int, default=0, help="evaluation seed, 0 <= S < 2**20 (default: 0)")
    ev.add_argument("--num-envs", type=int, default=64, help="parallel vehicles per wave (default: 64)")
    ev.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    ev.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario value, e.g. --set max_steps=200 --set flow.speed=0.5 (repeatable)",
    )
    ev.add_argument(
        "--out",
        default=None,
        help="report folder (must not exist; with several policies, one sub-folder per policy); default "
        "runs/eval/<policy>-<scenario>-seed<S>, suffixed -1, -2, ... if taken",
    )
    ev.add_argument("--progress", action="store_true", help="print a line per wave on stderr")
    ev.add_argument(
        "--rerun",
        default=None,
        metavar="FILE.rrd",
        help="also record the first episodes for the rerun viewer (several policies: FILE-<policy>.rrd)",
    )
    ev.add_argument("--rerun-episodes", type=int, default=4, help="episodes in the --rerun recording (default: 4)")
    ev.set_defaults(func=_evaluate)


def _add_scenarios(sub: argparse._SubParsersAction) -> None:
    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(func=_scenarios)


def _add_record(sub: argparse._SubParsersAction) -> None:
    from plume_rl.policies.registry import POLICY_NAMES

    rec = sub.add_parser(
        "record",
        help="record episodes of a policy for rerun (--out FILE.rrd), or the simulated plume (--out FILE.npz)",
        description="With --out FILE.rrd: runs POLICY (default dp) for --episodes evaluation episodes (default 10) "
        "and saves the plume, flow, path, detections, the DP expert's maps and the signals per step for the rerun "
        "viewer (docs/visualisation.md). With --out FILE.npz: records the simulated plume's concentration and flow "
        "on a grid (docs/recorded-plumes.md).",
    )
    rec.add_argument(
        "policy", nargs="?", default=None, help=f"{', '.join(POLICY_NAMES)}, a policy file or a run folder"
    )
    rec.add_argument("--scenario", default="paper", help="built-in name or YAML path (default: paper)")
    rec.add_argument("--episodes", type=int, default=None, help=".rrd: episodes to record (default 10)")
    rec.add_argument("--steps", type=int, default=None, help=".npz: env steps to record (default 300)")
    rec.add_argument(
        "--grid",
        type=int,
        nargs=2,
        default=None,
        metavar=("NX", "NY"),
        help=".npz: grid nodes (default 101 101); .rrd: flow arrows (default 12 12)",
    )
    rec.add_argument("--seed", type=int, default=0, help="evaluation seed (.rrd) or plume seed (.npz)")
    rec.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario value")
    rec.add_argument("--out", required=True, help="destination .rrd or .npz (must not exist)")
    rec.set_defaults(func=_record)


def _add_view(sub: argparse._SubParsersAction) -> None:
    vi = sub.add_parser("view", help="open a recording (.rrd) in the rerun viewer")
    vi.add_argument("file", help="an .rrd file from plume-rl record, evaluate --rerun or train --rerun")
    vi.add_argument("--print-command", action="store_true", help="print the viewer command instead of running it")
    vi.set_defaults(func=_view)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``plume-rl``: one ``_add_<name>`` call per subcommand."""
    from plume_rl.scaleout.cli import add_aggregate, add_sweep

    parser = argparse.ArgumentParser(prog="plume-rl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_evaluate(sub)
    _add_scenarios(sub)
    _add_record(sub)
    _add_view(sub)
    _add_demos(sub)
    _add_train(sub)
    _add_reproduce(sub)
    add_sweep(sub)
    add_aggregate(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``plume-rl`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse has printed its message; return its code so that callers see it too
        return e.code if isinstance(e.code, int) else 2
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"plume-rl: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
