"""How the env's cost grows with the batch ``B``, the vehicles per plume ``K`` and the episode length.

Each point is the transformed env (``plume_rl.transforms.standard_transforms``) on ``paper``, ``B = P x K`` vehicles,
stepped by ``benchmarks/env_throughput.py``'s worker (its own subprocess, warm-up, medians of ``--repeats``), with its
cheap head-upflow policy. The episode length is varied through ``max_steps`` (episodes are truncated there) and
measured: agent-steps per episode ended in the timed runs.

Prints a Markdown table (agent-steps/s and microseconds per agent-step) and, with ``--plot``, writes a log-log plot
of the cost per agent-step against ``B`` for each ``K``, and against the episode length. Example::

    python benchmarks/scaling.py --fused --plot docs/img/env_scaling.png      # ~15 min on 2 cores
    python benchmarks/scaling.py --batches 256,1024 --ks 1,16 --lengths ''    # a quick look
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from env_throughput import _run_worker  # noqa: E402  (the same worker, one subprocess per point)


def _points(batches: list[int], ks: list[int], lengths: list[int], k1_max: int) -> list[tuple[int, int, int | None]]:
    """``(B, K, max_steps)`` of every point: the batch sweep for each K, then the episode-length sweep."""
    pts: list[tuple[int, int, int | None]] = []
    for k in ks:
        pts += [(b, k, None) for b in batches if b % k == 0 and b >= k and (k > 1 or b <= k1_max)]
    for k in (ks[0], ks[-1]):
        pts += [(1024, k, n) for n in lengths if (1024, k, n) not in pts]
    return list(dict.fromkeys(pts))


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from plume_rl.files import atomic_write

    fig, (ax_b, ax_t) = plt.subplots(1, 2, figsize=(10, 4))
    for k in sorted({r["K"] for r in rows}):
        pts = sorted((r["B"], r["us"]) for r in rows if r["K"] == k and r["max_steps"] is None)
        if pts:
            ax_b.plot(*zip(*pts, strict=True), marker="o", label=f"K = {k}")
        pts = sorted((r["length"], r["us"]) for r in rows if r["K"] == k and r["B"] == 1024 and r["max_steps"])
        if pts:
            ax_t.plot(*zip(*pts, strict=True), marker="o", label=f"K = {k}, B = 1024")
    for ax, xlabel in ((ax_b, "vehicles B"), (ax_t, "mean episode length (agent-steps)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("µs per agent-step (env + transforms)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    ax_b.set_title("cost against the batch")
    ax_t.set_title("cost against the episode length")
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110))
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """Runs every point and prints the table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", default="256,1024,4096,16384", help="vehicle counts B")
    ap.add_argument("--ks", default="1,16,64", help="vehicles per plume K (the first and last also get --lengths)")
    ap.add_argument("--lengths", default="25,50,100", help="max_steps of the episode-length sweep at B = 1024")
    ap.add_argument("--k1-max", type=int, default=1024, help="largest B at K = 1 (one plume per vehicle)")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats per point (median reported)")
    ap.add_argument("--budget", type=float, default=1.0, help="seconds per repeat")
    ap.add_argument("--fused", action="store_true", help="FilamentPlume fused=True (the Numba loops)")
    ap.add_argument("--device", default="cpu", help="torch device")
    ap.add_argument("--plot", type=Path, default=None, help="write the log-log plot (PNG) here")
    args = ap.parse_args(argv)
    ints = lambda s: [int(v) for v in s.split(",") if v]  # noqa: E731
    points = _points(ints(args.batches), ints(args.ks), ints(args.lengths), args.k1_max)
    base = {
        "kind": "env_tf",
        "repeats": args.repeats,
        "steps": None,
        "budget_s": args.budget,
        "threads": len(os.sched_getaffinity(0)),
        "compile": False,
        "fast_noise": False,
        "fused": args.fused,
        "device": args.device,
    }
    t0 = time.perf_counter()
    print(f"scenario paper + standard transforms, device {args.device}, fused={args.fused}, medians of {args.repeats}")
    print()
    print("| B | P x K | max_steps | mean episode (agent-steps) | agent-steps/s | µs per agent-step | peak RSS |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for b, k, n in points:
        r = _run_worker({**base, "plumes": b // k, "k": k, "max_steps": n})
        if "error" in r:
            print(f"| {b} | {b // k} x {k} | {n or 'as shipped'} | error: {r['error']} | | | |", flush=True)
            continue
        rate = statistics.median(r["env_tf"])
        row = {"B": b, "K": k, "max_steps": n, "length": r["episode_steps"], "rate": rate, "us": 1e6 / rate}
        rows.append(row)
        print(
            f"| {b} | {b // k} x {k} | {n or 'as shipped'} | {row['length']:.1f} | {rate / 1e3:.1f} k | "
            f"{row['us']:.1f} | {r['rss_mib']:.0f} MiB |",
            flush=True,
        )
    if args.plot and rows:
        _plot(rows, args.plot)
        print(f"\nplot: {args.plot}")
    print(f"\n(total wall time {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
