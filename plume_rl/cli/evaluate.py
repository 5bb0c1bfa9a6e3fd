"""``plume-rl run``, ``plume-rl scenarios`` and ``plume-rl evaluate``."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from plume_rl.cli.options import (
    ArgumentError,
    device_arg,
    episode_options,
    evaluation_seed_arg,
    overrides,
    positive_int,
    progress_option,
    scenario_options,
    seed_option,
)

__all__ = ["add_evaluate", "add_run", "add_scenarios"]


# ------------------------------------------------------------------------------------------------ run, scenarios
def _run(args: argparse.Namespace) -> int:
    from plume_rl import OUTCOMES, make_env
    from plume_rl.evaluation import run_episodes, summarize
    from plume_rl.policies import RandomHeadingPolicy, UpflowPolicy

    env = make_env(args.scenario, args.num_envs, seed=args.seed, **overrides(args.set))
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
    for o in OUTCOMES[1:]:
        print(f"{o:<10}{round(s[f'frac_{o}'] * s['episodes']):>10d}{s[f'frac_{o}']:>10.1%}")
    print(
        f"\nsuccess rate {s['success_rate']:.1%}, mean steps {s['mean_steps']:.1f} "
        f"(found: {s['mean_steps_found']:.1f}), mean return {s['mean_reward']:.1f}"
    )
    print(f"{sum(r.steps for r in records)} episode steps in {elapsed:.1f} s")
    return 0


def add_run(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl run``."""
    run = sub.add_parser(
        "run",
        parents=[scenario_options(), episode_options(200, 64), seed_option("env and policy seed")],
        help="roll out a baseline policy and print the episode outcomes",
    )
    run.add_argument("--policy", choices=["upflow", "random"], default="upflow")
    run.set_defaults(func=_run)


def _scenarios(args: argparse.Namespace) -> int:
    from plume_rl import available_scenarios, load_scenario

    for name in available_scenarios():
        print(f"{name:<10}{load_scenario(name).description}")
    return 0


def add_scenarios(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl scenarios``."""
    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(func=_scenarios)


def _rerun_files(rerun: str | None, names: Sequence[str]) -> list[Path | None]:
    """The ``evaluate --rerun`` file of each policy (``FILE-<policy>.rrd`` for several), checked; ``None``: none."""
    if rerun is None:
        return [None] * len(names)
    from plume_rl.files import safe_name
    from plume_rl.viz.rerun_log import check_rrd_path

    base = check_rrd_path(rerun)
    if len(names) == 1:
        return [base]
    return [check_rrd_path(base.with_name(f"{base.stem}-{safe_name(n, 'policy')}.rrd")) for n in names]


def _evaluate(args: argparse.Namespace) -> int:
    import contextlib

    from plume_rl.evaluation.compare import prepare_comparison

    if args.rerun is not None and args.workers > 1:
        workers = args.workers
        raise ArgumentError(f"plume-rl evaluate: --rerun records in this process: give --workers 1, not {workers}")
    # Everything is checked, and every env and policy built, before the first episode runs.
    comparison = prepare_comparison(
        args.policies,
        args.scenario,
        episodes=args.episodes,
        seed=args.seed,
        num_envs=args.num_envs,
        device=args.device,
        overrides=overrides(args.set),
        out=args.out,
        workers=args.workers,
    )
    for warning in comparison.warnings:
        print(f"plume-rl: warning: {warning}", file=sys.stderr)
    rerun_files = _rerun_files(args.rerun, comparison.names)

    @contextlib.contextmanager
    def recording(i: int, name: str):
        if rerun_files[i] is None:
            yield None
            return
        from plume_rl.viz.rerun_log import rrd_file

        with rrd_file(rerun_files[i], episodes=min(args.rerun_episodes, args.num_envs)) as logger:
            yield logger
        print(f"{name}: wrote {rerun_files[i]} (the first {logger.episodes} episodes)", file=sys.stderr)

    def done(report: Any, folder: Path) -> None:
        s = report.summary
        print(
            f"{report.policy}: {report.episodes} episodes in {report.wall_time_s:.1f} s, "
            f"success {s['success_rate']:.1%}; wrote {folder}",
            file=sys.stderr,
        )

    _, table = comparison.run(progress=args.progress, observer=recording, on_report=done)
    print(
        f"Scenario '{comparison.scenario.name}', evaluation seed {args.seed}, {args.episodes} episodes "
        f"({args.num_envs} parallel vehicles)\n"
    )
    print(table, end="")
    return 0


def add_evaluate(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl evaluate``."""
    from plume_rl.policies.registry import POLICY_FILE, POLICY_NAMES

    ev = sub.add_parser(
        "evaluate",
        parents=[
            scenario_options(),
            episode_options(1000, 64, "episodes per policy"),
            seed_option("evaluation seed, 0 <= S < 2**20", evaluation_seed_arg),
            progress_option(),
        ],
        help="evaluate policies on fixed episodes and print Table I's metrics side by side",
        description="Evaluates each POLICY on the same fixed episodes (see docs/evaluation.md), prints a Markdown "
        "table with one column per policy (and, with several, each against the first episode by episode: the "
        "episodes only one found, McNemar's exact p, the paired steps difference), and writes summary.json and "
        "episodes.csv per policy.",
    )
    ev.add_argument(
        "policies",
        nargs="+",
        metavar="POLICY",
        help=f"a built-in policy ({', '.join(POLICY_NAMES)}), a policy file, or a run folder with {POLICY_FILE}",
    )
    ev.add_argument("--device", type=device_arg, default="cpu", help="torch device (default: %(default)s)")
    ev.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="processes that run the waves, one thread each: the same episodes and records, ~1.8x faster with 2 on "
        "2 cores; not for random, infotaxis or the DP experts (default: %(default)s)",
    )
    ev.add_argument(
        "--out",
        default=None,
        help="report folder (must not exist; with several policies, one sub-folder per policy); default "
        "runs/eval/<policy>-<scenario>-seed<S>, suffixed -1, -2, ... if taken",
    )
    ev.add_argument(
        "--rerun",
        default=None,
        metavar="FILE.rrd",
        help="also record the first episodes for the rerun viewer (several policies: FILE-<policy>.rrd)",
    )
    ev.add_argument(
        "--rerun-episodes", type=positive_int, default=4, help="episodes in the --rerun recording (default: 4)"
    )
    ev.set_defaults(func=_evaluate)
