"""What running trainings through Ray Tune costs: the engine's overhead per trial against plain in-process runs.

    python benchmarks/sweep_overhead.py                     # 4 tiny DDPG trainings, one at a time, 3 repeats
    python benchmarks/sweep_overhead.py --trials 8 --repeats 5

Each repeat trains the same ``--trials`` tiny runs (``ddpg`` on ``steady``, seconds each) twice:

* **in-process**: one after another with :func:`plume_rl.training.runner.train`, in this process;
* **engine**: as a sweep (:func:`plume_rl.scaleout.engine.run_sweep`), one trial at a time (``--cpus-per-trial`` =
  all cores), on a Ray instance the sweep starts and stops itself.

It prints the wall time of both, the engine's overhead per trial, ``(engine wall − in-process wall) / trials``
(Ray's start and stop, one worker process per trial importing torch and plume-rl, Tune's bookkeeping), and the same
per trial from inside the trials (wall outside the trainings' own ``train`` calls). Quote the medians, measured while
nothing else heavy runs: Ray runs its workers at ``nice 15``, so other load slows the engine far more than the
in-process runs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

TINY = (
    "scenario=steady",
    "env.num_envs=4",
    "env.overrides.max_steps=30",
    "collector.frames_per_batch=64",
    "collector.total_frames=256",
    "optim.batch_size=8",
    "replay.capacity=2000",
    "eval.episodes=8",
    "eval.num_envs=8",
)


def main() -> None:
    """Runs the repeats and prints their figures and medians."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    import torch

    from plume_rl.scaleout.engine import run_sweep
    from plume_rl.scaleout.spec import SweepSpec
    from plume_rl.training.runner import train

    cores = os.cpu_count() or 1
    torch.set_num_threads(cores)
    seeds = tuple(range(args.trials))
    rows = []
    for rep in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            for s in seeds:
                train("ddpg", [*TINY, f"seed={s}"], root=Path(tmp) / "plain" / f"seed{s}")
            plain = time.perf_counter() - t0
            t0 = time.perf_counter()
            outcome, _ = run_sweep(SweepSpec("ddpg", seeds, TINY), Path(tmp) / "sweep", cpus_per_trial=cores)
            engine = time.perf_counter() - t0
            assert not outcome.failed, outcome.failed
        per_trial = (engine - plain) / args.trials
        rows.append((plain, engine, per_trial, outcome.overhead_s))
        print(
            f"repeat {rep}: in-process {plain:.1f} s, engine {engine:.1f} s for {args.trials} trials: "
            f"overhead {per_trial:.1f} s per trial (outside the trainings, as the engine counts it: "
            f"{outcome.overhead_s:.1f} s)",
            flush=True,
        )
    med = [statistics.median(col) for col in zip(*rows, strict=True)]
    print(
        f"\nmedian of {args.repeats}: in-process {med[0]:.1f} s, engine {med[1]:.1f} s, overhead {med[2]:.1f} s per "
        f"trial ({med[3]:.1f} s outside the trainings), {cores} cores, one trial at a time"
    )


if __name__ == "__main__":
    main()
