"""What rerun logging costs an evaluation, and that it costs nothing when it is off.

Times ``Evaluation.run`` of one policy on ``paper`` three ways: without an observer (the default), with a
:class:`~plume_rl.viz.rerun_log.RerunEpisodeLogger` logging the first ``--logged`` episodes to memory, and the same
writing an ``.rrd`` file. Prints the medians of ``--repeats`` runs (each on a freshly prepared evaluation).

Usage::

    python benchmarks/rerun_overhead.py                       # surge-cast, 64 episodes, 4 logged, 5 repeats
    python benchmarks/rerun_overhead.py --policy dp --episodes 32 --logged 8
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="surge-cast")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--logged", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    import rerun as rr
    import torch

    from plume_rl.evaluation import prepare_evaluation
    from plume_rl.viz.rerun_log import RerunEpisodeLogger, rrd_file

    torch.set_num_threads(1)
    kw = {"episodes": args.episodes, "num_envs": args.episodes}

    def off() -> float:
        prep = prepare_evaluation(args.policy, args.scenario, **kw)
        t = time.perf_counter()
        prep.run()
        return time.perf_counter() - t

    def memory() -> float:
        prep = prepare_evaluation(args.policy, args.scenario, **kw)
        rec = rr.RecordingStream("bench")
        sink = rec.memory_recording()
        logger = RerunEpisodeLogger(rec, episodes=args.logged)
        t = time.perf_counter()
        prep.run(observer=logger)
        rec.flush()
        sink.drain_as_bytes()
        return time.perf_counter() - t

    def file() -> float:
        prep = prepare_evaluation(args.policy, args.scenario, **kw)
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            with rrd_file(Path(d) / "x.rrd", episodes=args.logged) as logger:
                prep.run(observer=logger)
            return time.perf_counter() - t

    off()  # warm-up
    results = {}
    for name, fn in (("no observer", off), ("rerun, memory", memory), ("rerun, .rrd file", file)):
        results[name] = statistics.median(fn() for _ in range(args.repeats))
    base = results["no observer"]
    head = f"{args.policy} on {args.scenario}: {args.episodes} episodes, {args.logged} logged"
    print(f"{head}, medians of {args.repeats}")
    for name, s in results.items():
        print(f"  {name:<18} {s:7.2f} s   ({s / base:5.2f}x)")


if __name__ == "__main__":
    main()
