"""``plume-rl demos``, ``plume-rl train`` and ``plume-rl reproduce``."""

from __future__ import annotations

import argparse
import sys

from plume_rl.cli.options import (
    episode_options,
    overrides,
    progress_option,
    scenario_options,
    seed_option,
)

__all__ = ["add_demos", "add_reproduce", "add_train"]


# ------------------------------------------------------------------------------------------------ demos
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
        extra_features=args.extra_features,
        only_successful=args.only_successful,
        overrides=overrides(args.set),
        expert_name=spec.name,
        progress=args.progress,
    )
    print(
        f"wrote {info.path}: {info.episodes} episodes ({info.steps} transitions, "
        f"ids {info.id_range[0]}..{info.id_range[1]}) of {info.episodes_run} run by '{spec.name}', "
        f"success rate {info.success_rate:.1%}"
    )
    return 0


def add_demos(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl demos``."""
    from plume_rl.policies.registry import POLICY_NAMES

    de = sub.add_parser(
        "demos",
        parents=[
            scenario_options(),
            episode_options(200, 64),
            seed_option("training-side seed (< 2**40)"),
            progress_option(),
        ],
        help="roll out an expert and write its episodes into replay-buffer storage (docs/demonstrations.md)",
    )
    de.add_argument("expert", nargs="?", default="dp", help=f"policy: {', '.join(POLICY_NAMES)} or a policy file")
    de.add_argument("--history", type=int, default=0, help="(o, a) pairs in the history entry (0: none)")
    de.add_argument(
        "--extra-features",
        nargs="*",
        default=[],
        metavar="NAME",
        help="optional observation features, as a recipe's env.extra_features (e.g. ever_detected, detection_offset)",
    )
    de.add_argument("--only-successful", action="store_true", help="keep only episodes that found the source")
    de.add_argument("--out", required=True, help="destination folder (must not exist)")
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


def add_train(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl train``."""
    from plume_rl.training.recipe import available_recipes

    tr = sub.add_parser(
        "train",
        help="train a recipe (recipes/*.yaml) in a new run folder, or resume a run",
        description="Trains RECIPE (default lstm_ddpg_supervised) with KEY=VALUE overrides, e.g. "
        "'plume-rl train lstm_ddpg optim.lr_actor=3e-4 collector.total_frames=50000'.",
    )
    tr.add_argument(
        "recipe",
        nargs="?",
        default=None,
        help=f"one of {', '.join(available_recipes())}, a YAML path, or a run folder (its saved config)",
    )
    tr.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="recipe values to replace")
    tr.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue a run from its last checkpoint")
    tr.add_argument("--root", default="runs/train", help="where new run folders go (default: runs/train)")
    tr.add_argument(
        "--rerun", action="store_true", help="after training, record episodes of the policy to RUN_DIR/episodes.rrd"
    )
    tr.add_argument("--rerun-episodes", type=int, default=4, help="episodes in that recording (default: 4)")
    tr.set_defaults(func=_train)


def _reproduce(args: argparse.Namespace) -> int:
    from plume_rl.scaleout.reproduce import reproduce

    run = {"seeds": tuple(args.seeds), "out": args.out, "scenario": args.scenario, "jobs": args.jobs}
    folder, table = reproduce(args.profile, **run, address=args.address)
    print(table, end="")
    print(f"wrote {folder}", file=sys.stderr)
    return 0


def add_reproduce(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl reproduce``."""
    from plume_rl.scaleout.reproduce import PROFILES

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
