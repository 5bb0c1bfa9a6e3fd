"""``plume-rl stats``: plume statistics of a scenario's simulated plume or of recorded plume files."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import TYPE_CHECKING

from plume_rl.cli.options import overrides, positive_float, positive_int
from plume_rl.files import atomic_directory

if TYPE_CHECKING:
    from plume_rl.analysis import PlumeStatistics

__all__ = ["add_stats"]


def _stats(args: argparse.Namespace) -> int:
    from plume_rl.analysis import to_markdown, write_files

    with contextlib.ExitStack() as stack:  # --out: refused before any measuring if taken; filled all at once
        out = None if args.out is None else stack.enter_context(atomic_directory(args.out, allow_empty=True))
        stats = _measure(args)
        print(to_markdown(stats))
        if out is not None:
            write_files(stats, out)
    if args.out is not None:
        print(f"wrote {Path(args.out) / 'stats.md'} and its plots")
    return 0


def _measure(args: argparse.Namespace) -> PlumeStatistics:
    from plume_rl.analysis import measure_files, measure_scenario

    targets = [Path(t) for t in args.target]
    files = [t for t in targets if t.suffix == ".npz"]
    if files and len(files) != len(targets):
        raise ValueError("give either one scenario or one or more recorded .npz files, not both")
    if files:
        if args.threshold is None:
            raise ValueError("a recording carries no detection threshold: give --threshold")
        if args.set:
            raise ValueError("--set overrides a scenario; recorded files take none")
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise FileNotFoundError(f"no recording {missing[0]!r}")
        kwargs = {}
        if args.speed is not None:
            kwargs["speed"] = args.speed
        stats = measure_files(files, threshold=args.threshold, downstream=args.downstream, **kwargs)
    else:
        if len(targets) != 1:
            raise ValueError(f"give one scenario, got {len(targets)}: {[str(t) for t in targets]}")
        extra = overrides(args.set)
        if args.speed is not None:
            extra["vehicle_speed"] = args.speed
        stats = measure_scenario(
            args.target[0],
            plumes=args.plumes,
            steps=args.steps,
            grid=tuple(args.grid),
            seed=args.seed,
            threshold=args.threshold,
            downstream=args.downstream,
            **extra,
        )
    return stats


def add_stats(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl stats``."""
    st = sub.add_parser(
        "stats",
        help="plume statistics (intermittency, width, meander, whiffs) of a scenario or of recorded plumes",
        description="Measures a plume in the frame of its time-mean flow, as functions of the distance downstream of "
        "the source: the time-mean profile and its width, intermittency on the centreline and across it, the "
        "concentration PDF and fluctuation intensity, the meander's amplitude and time scale, whiff and blank "
        "durations, and the detections of sensors moving straight upflow from the start region "
        "(docs/plume-statistics.md). TARGET is a scenario (its plumes are simulated and recorded first) or one or "
        "more recorded .npz files (docs/recorded-plumes.md). Prints a Markdown table; --out also writes it with "
        "PNG plots.",
    )
    st.add_argument("target", nargs="+", metavar="SCENARIO_OR_RECORDING", help="a scenario name or YAML, or .npz files")
    st.add_argument("--threshold", type=float, default=None, help="detection threshold (default: the scenario's)")
    st.add_argument(
        "--downstream",
        type=positive_float,
        nargs="+",
        default=[10.0, 20.0, 30.0],
        metavar="M",
        help="distances downstream of the source for the table (default: 10 20 30)",
    )
    st.add_argument(
        "--speed",
        type=positive_float,
        default=None,
        help="path sensors' speed, m/s (default: the scenario's vehicle speed; 1 for recordings)",
    )
    st.add_argument(
        "--plumes", type=positive_int, default=1, help="scenario: plumes to record, seeds SEED, SEED+1, ..."
    )
    st.add_argument("--steps", type=positive_int, default=150, help="scenario: env steps per plume (default: 150)")
    st.add_argument(
        "--grid",
        type=positive_int,
        nargs=2,
        default=[101, 101],
        metavar=("NX", "NY"),
        help="scenario: grid nodes (default: 101 101)",
    )
    st.add_argument("--seed", type=int, default=0, help="scenario: seed of the first plume (default: 0)")
    st.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario: override a value")
    st.add_argument("--out", default=None, help="a new folder for stats.md and the plots")
    st.set_defaults(func=_stats)
