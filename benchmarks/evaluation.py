"""The cost of the evaluation protocol: episodes per second of ``evaluate``, with the scenario's plume and fused.

    python benchmarks/evaluation.py                                   # surge/cast, 1,000 episodes, 100 per wave
    python benchmarks/evaluation.py --policy runs/train/lstm_ddpg/policy.pt --repeats 5 --threads 1

Each repeat runs the protocol's ``evaluate`` on ``--episodes`` episodes of evaluation seed ``--seed`` at
``--num-envs`` vehicles per wave, once on the scenario's own plume kernels and once with ``plume.fused`` (the Numba
loops of the ``fast`` extra: what ``eval.fused`` gives a recipe's validation and finalist episodes), in turn, so that
both see the same hour of this shared host. It prints the median wall time of each and their ratio, and the success
of each (the two streams give different episodes with the same statistics, so the successes differ by their noise).
The first fused call may compile the loops (cached on disk afterwards); a warm-up evaluation runs first.
"""

from __future__ import annotations

import argparse
import statistics
import time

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
    ap.add_argument("--threads", type=int, default=2, help="torch threads")
    args = ap.parse_args()
    if not fused.AVAILABLE:
        raise SystemExit('the fused loops need Numba: pip install "plume-rl[fast]"')
    torch.set_num_threads(args.threads)
    kinds = {"eager": None, "fused": {"plume": {"fused": True}}}

    def run(overrides: dict | None, episodes: int) -> tuple[float, float]:
        t0 = time.perf_counter()
        report = evaluate(
            args.policy, args.scenario, episodes=episodes, seed=args.seed, num_envs=args.num_envs, overrides=overrides
        )
        return time.perf_counter() - t0, report.summary["success_rate"]

    for overrides in kinds.values():  # warm-up: imports, the fused loops' compilation or cache load
        run(overrides, args.num_envs)
    times: dict[str, list[float]] = {k: [] for k in kinds}
    success: dict[str, float] = {}
    for _ in range(args.repeats):
        for kind, overrides in kinds.items():
            wall, success[kind] = run(overrides, args.episodes)
            times[kind].append(wall)
    med = {k: statistics.median(v) for k, v in times.items()}
    head = f"{args.policy} on {args.scenario}: {args.episodes} episodes, {args.num_envs} per wave"
    print(f"{head}, {args.threads} threads")
    for kind in kinds:
        walls = ", ".join(f"{t:.1f}" for t in times[kind])
        print(
            f"  {kind:5s}: median {med[kind]:.1f} s ({walls}), {args.episodes / med[kind]:.1f} episodes/s, "
            f"success {100 * success[kind]:.1f} %"
        )
    print(f"  fused / eager: {med['eager'] / med['fused']:.2f}x faster")


if __name__ == "__main__":
    main()
