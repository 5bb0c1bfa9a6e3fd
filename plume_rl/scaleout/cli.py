"""``plume-rl sweep`` and ``plume-rl aggregate``: the subcommands of the scale-out, added by :mod:`plume_rl.cli`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_aggregate", "add_sweep"]


def _print_report(files: dict[str, Path]) -> None:
    print(files["markdown"].read_text(encoding="utf-8"), end="")
    print(f"wrote {files['markdown']}, {files['json'].name} and {files['png'].name}", file=sys.stderr)


def _sweep(args: argparse.Namespace) -> int:
    from plume_rl.scaleout.engine import run_sweep
    from plume_rl.scaleout.spec import SweepError, SweepSpec, parse_grid, parse_seeds

    if args.resume is not None:
        if args.recipe is not None or args.overrides or args.grid or args.seeds is not None or args.out is not None:
            raise SweepError(
                "--resume continues the sweep saved in DIR: give no recipe, overrides, --grid, --seeds, --out"
            )
        spec, out = SweepSpec.load(args.resume), Path(args.resume)
    else:
        if args.recipe is None:
            raise SweepError("give a RECIPE to sweep (or --resume DIR)")
        recipe = args.recipe
        if recipe.endswith((".yaml", ".yml")):  # the spec must still find it when resumed from elsewhere
            recipe = str(Path(recipe).resolve())
        seeds = parse_seeds(args.seeds if args.seeds is not None else "0")
        spec = SweepSpec(recipe, tuple(seeds), tuple(args.overrides), parse_grid(args.grid))
        out = None if args.out is None else Path(args.out)  # run_sweep makes the default one once all is checked
    n = len(spec.trials())
    print(f"sweep: {n} trials ({len(spec.configs())} configurations x {len(spec.seeds)} seeds)", file=sys.stderr)
    outcome, files = run_sweep(
        spec, out, resume=args.resume is not None, address=args.address, cpus_per_trial=args.cpus_per_trial
    )
    print(f"sweep folder: {outcome.sweep_dir}", file=sys.stderr)
    if outcome.skipped:
        print(f"{len(outcome.skipped)} trials had finished before and were not run again", file=sys.stderr)
    for trial_id, error in outcome.failed.items():
        print(f"trial {trial_id} failed: {error}", file=sys.stderr)
    if files:
        _print_report(files)
    print(
        f"{len(outcome.finished)} of {n} trials finished, {len(outcome.failed)} failed, "
        f"in {outcome.wall_s / 60:.1f} min",
        file=sys.stderr,
    )
    return 1 if outcome.failed else 0


def add_sweep(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl sweep``."""
    from plume_rl.training.recipe import available_recipes

    sw = sub.add_parser(
        "sweep",
        help="train a recipe on several seeds and grid values on Ray Tune, then write one aggregated report",
        description="Trains RECIPE on every seed x every --grid combination as Ray Tune trials, each an ordinary "
        "run folder under DIR/runs, and writes DIR/report.md, report.json and learning_curves.png. "
        "Example: 'plume-rl sweep ddpg collector.total_frames=50000 --seeds 0-2 --grid optim.lr_actor=1e-4,3e-4'.",
    )
    sw.add_argument("recipe", nargs="?", default=None, help=f"one of {', '.join(available_recipes())}, or a YAML path")
    sw.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="recipe values to replace in every trial")
    sw.add_argument("--seeds", default=None, help="training seeds: 0-4, 0,2,5 or 0-2,7 (default: 0)")
    sw.add_argument("--grid", nargs="+", default=[], metavar="KEY=V1,V2", help="values to sweep (every combination)")
    sw.add_argument("--address", default=None, help="a Ray cluster: auto, HOST:PORT or ray://HOST:PORT")
    sw.add_argument("--cpus-per-trial", type=int, default=1, help="CPUs (and torch threads) per trial (default: 1)")
    sw.add_argument("--out", default=None, help="the sweep folder (new or empty); default runs/sweeps/<recipe>")
    sw.add_argument("--resume", default=None, metavar="DIR", help="continue an interrupted sweep")
    sw.set_defaults(func=_sweep)


def _aggregate(args: argparse.Namespace) -> int:
    from plume_rl.scaleout.aggregate import aggregate_runs, write_report

    results = aggregate_runs(args.dirs)
    out = Path(args.out) if args.out is not None else Path(args.dirs[0])
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out}: is a file, not a folder")
    _print_report(write_report(results, out))
    return 0


def add_aggregate(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl aggregate``."""
    ag = sub.add_parser(
        "aggregate",
        help="one report (success per seed, mean ± std, worst seed, ...) over run folders made any way",
        description="Finds the finished run folders in DIR... (run folders, or folders holding them), groups them "
        "by configuration (configs equal but for the seed) and writes report.md, report.json and "
        "learning_curves.png.",
    )
    ag.add_argument("dirs", nargs="+", metavar="DIR", help="run folders, or folders holding them")
    ag.add_argument("--out", default=None, help="where the report goes (default: the first DIR)")
    ag.set_defaults(func=_aggregate)
