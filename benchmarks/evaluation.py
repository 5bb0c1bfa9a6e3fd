"""The cost of the evaluation protocol: episodes per second of ``evaluate``, with the scenario's plume and fused,
in this process and in worker processes.

    python benchmarks/evaluation.py                                   # surge/cast, 1,000 episodes, 100 per wave
    python benchmarks/evaluation.py --policy runs/train/lstm_ddpg/policy.pt --repeats 5 --threads 1
    python benchmarks/evaluation.py --policy runs/train/lstm_ddpg/policy.pt --workers 2 --threads 1 --no-fused

Each repeat runs the protocol's ``evaluate`` on ``--episodes`` episodes of evaluation seed ``--seed`` at
``--num-envs`` vehicles per wave, once on the scenario's own plume kernels and once with ``plume.fused`` (the Numba
loops of the ``fast`` extra: what ``eval.fused`` gives a recipe's validation and finalist episodes), and with
``--workers N > 1`` once more on the scenario's kernels in ``N`` worker processes (``eval.workers``), in turn, so that
all see the same hour of this shared host. It prints the median wall time of each and their ratios, and the success
of each (the two plume streams give different episodes with the same statistics, so their successes differ by their
noise; the workers must give the very records of this process, which it checks). A warm-up evaluation of each kind
runs first: the first fused call may compile the loops (cached on disk afterwards), and the first call with workers
starts their pool.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from typing import Any

import torch

from plume_rl.evaluation import evaluate
from plume_rl.physics import fused


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--policy", default="surge-cast", help="a policy name or a policy file")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--num-envs", type=int, default=100, help="vehicles per wave (the recipes' eval.num_envs)")
    ap.add_argument("--seed", type=int, default=1, help="evaluation seed (1: the recipes' validation episodes)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="torch threads of this process")
    ap.add_argument("--workers", type=int, default=1, help="also time the waves in this many worker processes")
    ap.add_argument("--no-fused", action="store_true", help="leave out the fused loops")
    args = ap.parse_args()
    if not args.no_fused and not fused.AVAILABLE:
        raise SystemExit('the fused loops need Numba: pip install "plume-rl[fast]" (or give --no-fused)')
    torch.set_num_threads(args.threads)
    kinds: dict[str, tuple[dict | None, int]] = {"eager": (None, 1)}
    if not args.no_fused:
        kinds["fused"] = ({"plume": {"fused": True}}, 1)
    if args.workers > 1:
        kinds[f"{args.workers} workers"] = (None, args.workers)

    def run(kind: str, episodes: int) -> tuple[float, Any]:
        overrides, workers = kinds[kind]
        t0 = time.perf_counter()
        report = evaluate(
            args.policy,
            args.scenario,
            episodes=episodes,
            seed=args.seed,
            num_envs=args.num_envs,
            overrides=overrides,
            workers=workers,
        )
        return time.perf_counter() - t0, report

    for kind in kinds:  # warm-up: imports, the fused loops' compilation or cache load, the workers' start
        run(kind, args.num_envs)
    times: dict[str, list[float]] = {k: [] for k in kinds}
    reports: dict[str, Any] = {}
    for _ in range(args.repeats):
        for kind in kinds:
            wall, reports[kind] = run(kind, args.episodes)
            times[kind].append(wall)
    med = {k: statistics.median(v) for k, v in times.items()}
    head = f"{args.policy} on {args.scenario}: {args.episodes} episodes, {args.num_envs} per wave"
    print(f"{head}, {args.threads} threads in this process")
    for kind in kinds:
        walls = ", ".join(f"{t:.1f}" for t in times[kind])
        print(
            f"  {kind:9s}: median {med[kind]:.1f} s ({walls}), {args.episodes / med[kind]:.1f} episodes/s, "
            f"success {100 * reports[kind].summary['success_rate']:.1f} %"
        )
    for kind in kinds:
        if kind != "eager":
            print(f"  {kind} / eager: {med['eager'] / med[kind]:.2f}x faster")
    if args.workers > 1:  # repr: exact floats, and NaN equal to NaN
        here, there = ([repr(dataclasses.astuple(r)) for r in reports[k].records] for k in ("eager", kind))
        print(f"  {kind} give the records of this process: {'yes' if here == there else 'NO'}")


if __name__ == "__main__":
    main()
