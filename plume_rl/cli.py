"""The ``plume-rl`` command.

``plume-rl run`` rolls out a baseline policy on a scenario and prints the episode outcomes; ``plume-rl scenarios``
lists the built-in scenarios; ``plume-rl record`` writes the simulator's plume to a recorded-plume file.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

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
    from plume_rl.record import record_plume

    path = record_plume(args.scenario, steps=args.steps, grid=tuple(args.grid), seed=args.seed, path=args.out)
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``plume-rl``."""
    parser = argparse.ArgumentParser(prog="plume-rl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="roll out a baseline policy and print the episode outcomes")
    run.add_argument("--scenario", default="paper", help="built-in name or YAML path (default: paper)")
    run.add_argument("--policy", choices=["upflow", "random"], default="upflow")
    run.add_argument("--episodes", type=int, default=200)
    run.add_argument("--num-envs", type=int, default=64, help="parallel vehicles")
    run.add_argument("--seed", type=int, default=0)
    run.set_defaults(func=_run)

    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(func=_scenarios)

    rec = sub.add_parser("record", help="record the simulated plume (concentration and flow) to an .npz file")
    rec.add_argument("--scenario", default="paper")
    rec.add_argument("--steps", type=int, default=300)
    rec.add_argument("--grid", type=int, nargs=2, default=[101, 101], metavar=("NX", "NY"))
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--out", required=True, help="destination .npz (must not exist)")
    rec.set_defaults(func=_record)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``plume-rl`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"plume-rl: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
