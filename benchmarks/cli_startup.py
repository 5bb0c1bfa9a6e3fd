"""Start-up time of the ``plume-rl`` command: ``python -m plume_rl.cli --help`` (and ``--version``), wall time.

Issue 14's target is under 1 s for ``--help``: the command's parser must not import torch. Medians of ``--repeats``
fresh processes. Example::

    python benchmarks/cli_startup.py --repeats 7
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

TARGET_S = 1.0


def main(argv: list[str] | None = None) -> None:
    """Times fresh ``plume-rl`` processes and prints the medians."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5, help="fresh processes per command (median reported)")
    args = ap.parse_args(argv)
    for flag in ("--help", "--version"):
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "plume_rl.cli", flag], check=True, capture_output=True)
            times.append(time.perf_counter() - t0)
        med = statistics.median(times)
        verdict = "met" if med < TARGET_S else "missed"
        print(f"plume-rl {flag}: {med:.2f} s (median of {args.repeats}; target < {TARGET_S:.0f} s: {verdict})")


if __name__ == "__main__":
    main()
