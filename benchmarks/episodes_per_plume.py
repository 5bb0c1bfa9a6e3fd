"""What ``episodes_per_plume`` does to training episodes: outcome statistics and speed, against a plume per episode.

Runs surge/cast (the strongest classical baseline) in the batched env with partial resets, as a training collector
does, for ``--episodes`` episodes per setting, and prints the success rate (Wilson 95 % interval), the mean steps of
found episodes and the agent-steps/s of the run (warm-up excluded). The evaluation protocol is not affected: it
fully resets every wave, which always redraws the plumes.

    python benchmarks/episodes_per_plume.py                      # E = 1, 2, 4 on paper, 256 vehicles, 3000 episodes
    python benchmarks/episodes_per_plume.py --fused --values 1,4
"""

from __future__ import annotations

import argparse
import time

import torch

import plume_rl
from plume_rl.evaluation import run_episodes, summarize, wilson_interval
from plume_rl.policies.registry import resolve_policy
from plume_rl.transforms import standard_transforms


def measure(e: int, args: argparse.Namespace) -> dict[str, float]:
    """Outcome statistics and throughput of ``args.episodes`` surge/cast episodes with ``episodes_per_plume = e``."""
    plume = {"fused": True} if args.fused else {}
    base = plume_rl.make_env(args.scenario, args.num_envs, seed=args.seed, episodes_per_plume=e, plume=plume)
    env = standard_transforms(base)
    policy = resolve_policy("surge-cast", seed=args.seed).build(env)
    run_episodes(env, policy, args.num_envs)  # warm-up: the spare pool grows to the reset rate
    t0 = time.perf_counter()
    records = run_episodes(env, policy, args.episodes)
    wall = time.perf_counter() - t0
    s = summarize(records)
    lo, hi = wilson_interval(int(round(s["success_rate"] * len(records))), len(records))
    steps = sum(r.steps for r in records)
    rate = steps / wall
    return {"success": s["success_rate"], "lo": lo, "hi": hi, "steps_found": s["mean_steps_found"], "rate": rate}


def main() -> None:
    """Prints one row per value of ``episodes_per_plume``."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--values", default="1,2,4", help="episodes_per_plume values")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--num-envs", type=int, default=256)
    ap.add_argument("--episodes", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fused", action="store_true", help="plume.fused: true (the Numba loops)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    what = f"{args.num_envs} vehicles (K = 1), {args.episodes} episodes, fused={args.fused}"
    print(f"surge/cast on {args.scenario}, {what}")
    print(f"{'E':>3} {'success':>8} {'95 % interval':>16} {'steps (found)':>14} {'agent-steps/s':>14}")
    for e in (int(v) for v in args.values.split(",")):
        with torch.inference_mode():
            r = measure(e, args)
        interval = f"[{100 * r['lo']:.1f}, {100 * r['hi']:.1f}]"
        print(f"{e:>3} {100 * r['success']:>7.1f}% {interval:>16} {r['steps_found']:>14.1f} {r['rate']:>14.0f}")


if __name__ == "__main__":
    main()
