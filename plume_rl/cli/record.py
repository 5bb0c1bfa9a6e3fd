"""``plume-rl record`` (episodes for rerun, or the simulated plume) and ``plume-rl view``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from plume_rl.cli.options import (
    index_list,
    overrides,
    positive_int,
    scenario_options,
    seed_option,
)

__all__ = ["add_record", "add_view"]


# ------------------------------------------------------------------------------------------------ record, view
def _record(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix == ".npz":  # the simulated plume as a recorded-plume file
        if args.policy is not None or args.episodes is not None or args.episode_ids is not None:
            raise ValueError("--out FILE.npz records the plume alone: give no POLICY, --episodes or --episode-ids")
        from plume_rl.envs.record import record_plume

        steps = 300 if args.steps is None else args.steps
        grid = (101, 101) if args.grid is None else tuple(args.grid)
        path = record_plume(args.scenario, steps=steps, grid=grid, seed=args.seed, path=out, **overrides(args.set))
        print(f"wrote {path} ({steps + 1} frames, grid {grid[0]} x {grid[1]})")
        return 0
    if out.suffix != ".rrd":
        raise ValueError(f"--out must end in .rrd (episodes for rerun) or .npz (the plume), got '{out}'")
    if args.steps is not None:
        raise ValueError("--steps applies to --out FILE.npz; episodes run until they end")
    from plume_rl.viz.rerun_log import record_episodes

    # record_episodes checks --episodes, --episode-ids and --num-envs against each other
    summary = record_episodes(
        args.policy or "dp",
        args.scenario,
        out=out,
        episodes=10 if args.episodes is None and args.episode_ids is None else args.episodes,
        seed=args.seed,
        overrides=overrides(args.set),
        flow_grid=(12, 12) if args.grid is None else tuple(args.grid),
        episode_ids=args.episode_ids,
        num_envs=args.num_envs,
    )
    outcomes = ", ".join(f"{i}: {o} ({k} steps)" for i, (o, k) in zip(summary.indices, summary.episodes, strict=True))
    print(f"wrote {summary.path}: {len(summary.episodes)} episodes of '{summary.policy}': {outcomes}")
    print(f"open it with: plume-rl view {summary.path}")
    return 0


def add_record(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl record``."""
    from plume_rl.policies.registry import POLICY_NAMES

    rec = sub.add_parser(
        "record",
        parents=[scenario_options(), seed_option("evaluation seed (.rrd) or plume seed (.npz)")],
        help="record episodes of a policy for rerun (--out FILE.rrd), or the simulated plume (--out FILE.npz)",
        description="With --out FILE.rrd: runs POLICY (default dp) for --episodes evaluation episodes (default 10) "
        "and saves the plume, flow, path, detections, the DP expert's maps and the signals per step for the rerun "
        "viewer (docs/visualisation.md). With --out FILE.npz: records the simulated plume's concentration and flow "
        "on a grid (docs/recorded-plumes.md).",
    )
    rec.add_argument(
        "policy", nargs="?", default=None, help=f"{', '.join(POLICY_NAMES)}, a policy file or a run folder"
    )
    rec.add_argument("--episodes", type=positive_int, default=None, help=".rrd: episodes to record (default 10)")
    rec.add_argument(
        "--episode-ids",
        type=index_list,
        default=None,
        metavar="I,J,...",
        help=".rrd: record these episodes of the evaluation (e.g. those plume-rl evaluate A B lists as found by only "
        "one of them); with --num-envs",
    )
    rec.add_argument(
        "--num-envs",
        type=positive_int,
        default=None,
        help=".rrd: the vehicles per wave the --episode-ids refer to (plume-rl evaluate's --num-envs)",
    )
    rec.add_argument("--steps", type=positive_int, default=None, help=".npz: env steps to record (default 300)")
    rec.add_argument(
        "--grid",
        type=int,
        nargs=2,
        default=None,
        metavar=("NX", "NY"),
        help=".npz: grid nodes (default 101 101); .rrd: flow arrows (default 12 12)",
    )
    rec.add_argument("--out", required=True, help="destination .rrd or .npz (must not exist)")
    rec.set_defaults(func=_record)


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


def add_view(sub: argparse._SubParsersAction) -> None:
    """Adds ``plume-rl view``."""
    vi = sub.add_parser("view", help="open a recording (.rrd) in the rerun viewer")
    vi.add_argument("file", help="an .rrd file from plume-rl record, evaluate --rerun or train --rerun")
    vi.add_argument("--print-command", action="store_true", help="print the viewer command instead of running it")
    vi.set_defaults(func=_view)
