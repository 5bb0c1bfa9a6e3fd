"""Peak resident memory over a long run of the env: it must stay flat (no growth with the number of steps).

Steps ``paper`` with ``--vehicles`` vehicles (K = 1, partial resets, the standard transforms, head-upflow actions) for
``--steps`` env steps and prints the process's resident and peak memory every ``--every`` steps, then the growth of
the peak over the second half of the run (after the spare pool has settled).

    python benchmarks/memory_soak.py --fused                         # 1024 vehicles, 1000 env steps (~10^6 agent-steps)
"""

from __future__ import annotations

import argparse
import os
import resource
import time

import torch

import plume_rl
from plume_rl.transforms import standard_transforms


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    """Runs the soak and prints the memory curve."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--fused", action="store_true", help="plume.fused: true")
    args = ap.parse_args()
    torch.set_num_threads(2)
    plume = {"fused": True} if args.fused else {}
    env = standard_transforms(plume_rl.make_env("paper", args.vehicles, seed=0, plume=plume))
    td = env.reset()
    t0 = time.perf_counter()
    print(f"{'env steps':>9} {'agent-steps':>12} {'RSS MiB':>8} {'peak MiB':>9} {'spares':>7} {'s':>6}")
    peaks = []
    with torch.inference_mode():
        for step in range(1, args.steps + 1):
            flow = td["flow"]
            td["action"] = torch.atan2(-flow[..., 1:2], -flow[..., 0:1])
            _, td = env.step_and_maybe_reset(td)
            if step % args.every == 0:
                peaks.append((step, _peak_mib()))
                spares, wall = env.base_env.spare_plumes, time.perf_counter() - t0
                mem = f"{_rss_mib():>8.0f} {_peak_mib():>9.0f}"
                print(f"{step:>9} {step * args.vehicles:>12} {mem} {spares:>7} {wall:>6.0f}")
    half = [p for s, p in peaks if s > args.steps // 2]
    if len(half) >= 2:
        print(f"peak growth over the second half: {half[-1] - half[0]:.0f} MiB")


if __name__ == "__main__":
    main()
