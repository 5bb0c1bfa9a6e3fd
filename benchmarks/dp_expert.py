"""Cost per step of the DP expert's map update (Algorithm 1): the sparse O(horizon · m) update against the dense one.

Usage::

    python benchmarks/dp_expert.py                       # B = 64, m = 100, 400 (dense too), 1600 (sparse only)
    python benchmarks/dp_expert.py --blocks 20 40 --dense-max 400 --repeats 7

Prints, per block count ``m``, the median over ``--repeats`` runs of the time per update (ms) of
:class:`~plume_rl.policies.dp_expert.HMMSourceMap` and :class:`~plume_rl.policies.dp_expert.DenseHMMSourceMap`, after
``--warmup`` updates (at least ``horizon``, so that the sparse map runs its full backward pass), and checks on a
separate short run that both give the same ``π``. Random flows and detections drive the maps; the flow estimate and
the env are left out.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from plume_rl.physics.grid import Rect
from plume_rl.policies.blocks import BlockGrid, transition_stencil
from plume_rl.policies.dp_expert import DenseHMMSourceMap, HMMSourceMap


def _drive(maps, grid: BlockGrid, steps: int, gen: torch.Generator, batch: int) -> list[float]:
    times: list[list[float]] = [[] for _ in maps]
    for _ in range(steps):
        flow = torch.randn(batch, grid.m, 2, generator=gen) * 0.3 + torch.tensor([1.0, 0.0])
        s, n = transition_stencil(flow, grid, 1.0, diffusivity=0.5)
        block = torch.randint(0, grid.m, (batch,), generator=gen)
        det = torch.rand(batch, generator=gen) < 0.3
        for i, mp in enumerate(maps):
            t0 = time.perf_counter()
            mp.update(s, n, block, det)
            times[i].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times]


def main() -> None:
    """Runs the benchmark and prints a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--blocks", type=int, nargs="+", default=[10, 20, 40], help="n for n x n blocks")
    ap.add_argument("--dense-max", type=int, default=400, help="largest m to run the dense reference on")
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--steps", type=int, default=10, help="timed updates per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"B = {args.batch}, horizon = {args.horizon}, {args.threads} threads; median ms per update")
    print(f"{'m':>6}{'sparse':>12}{'dense':>12}{'speed-up':>10}{'max |Δπ|':>12}")
    for nb in args.blocks:
        grid = BlockGrid(Rect(0.0, 100.0, 0.0, 100.0), nb, nb)
        with_dense = grid.m <= args.dense_max
        sparse_t, dense_t = [], []
        for r in range(args.repeats):
            gen = torch.Generator().manual_seed(r)
            sparse = HMMSourceMap(args.batch, grid, horizon=args.horizon)
            _drive([sparse], grid, max(args.warmup, args.horizon), gen, args.batch)  # full-depth backward pass
            sparse_t.append(_drive([sparse], grid, args.steps, gen, args.batch)[0])
            if with_dense:  # the dense cost does not depend on the history
                dense = DenseHMMSourceMap(args.batch, grid)
                _drive([dense], grid, 1, gen, args.batch)
                dense_t.append(_drive([dense], grid, max(1, args.steps // 3), gen, args.batch)[0])
        s = 1e3 * statistics.median(sparse_t)
        if with_dense:
            check = [HMMSourceMap(args.batch, grid, horizon=args.horizon), DenseHMMSourceMap(args.batch, grid)]
            _drive(check, grid, min(20, args.horizon), torch.Generator().manual_seed(99), args.batch)
            err = float((check[0].pi - check[1].pi).abs().max())
            d = 1e3 * statistics.median(dense_t)
            print(f"{grid.m:>6}{s:>12.2f}{d:>12.2f}{d / s:>10.1f}{err:>12.1e}", flush=True)
        else:
            print(f"{grid.m:>6}{s:>12.2f}{'-':>12}{'-':>10}{'-':>12}", flush=True)


if __name__ == "__main__":
    main()
