"""Distributed collection: frames/s with 1, 2 and 4 collector workers, local processes and Ray actors.

    python benchmarks/collection_workers.py                           # lstm_ddpg, local 1/2/4 and ray 1/2/4, 3 repeats
    python benchmarks/collection_workers.py --backends local --workers 1 2 --repeats 5
    python benchmarks/collection_workers.py --train-frames 16384      # + whole-training frames/s per set-up

For each set-up (``collector.backend``, ``collector.workers``) it builds the recipe's env, networks and exploration
with the package's blocks, makes the collector as the recipe does (:func:`plume_rl.training.collection
.make_collector`; workers = 1 with ``local`` is the single in-process ``Collector``) and prints:

* **start**: seconds from making the collector to its first batch (process spawn or Ray start, env builds);
* **collect**: frames/s after that first batch, with ``update_policy_weights_`` after every batch as in training;
* **train** (with ``--train-frames``): frames/s of the training loop of ``plume-rl train RECIPE`` with that
  collector (collection, storage, ``optim.updates_per_batch`` updates per batch), no pretraining, read from the
  run's summary.

Each worker steps a batched env of the recipe's ``env.num_envs`` vehicles; ``collector.frames_per_batch`` frames
per batch over all workers. Quote medians, measured while nothing else heavy runs: the machine has 2 cores, and Ray
runs its actors at ``nice 15``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import tempfile
import time

import torch
from tensordict.nn import TensorDictSequential

from plume_rl.modules import make_primers
from plume_rl.training.blocks import ddpg_networks, exploration_module, training_env
from plume_rl.training.collection import WorkerEnv, make_collector, merged_batches
from plume_rl.training.recipe import load_recipe


def collect(recipe: str, backend: str, workers: int, frames: int) -> tuple[float, float]:
    """``(start_s, frames_per_s)`` of one collector of the recipe's set-up over ``frames`` frames after its first."""
    cfg = load_recipe(recipe, [f"collector.workers={workers}", f"collector.backend={backend}"])
    x = cfg.exploration
    env_args = dict(history=cfg.env.history, window=cfg.env.window, overrides=cfg.env.training_overrides())
    env = training_env(cfg.scenario, cfg.env.num_envs, seed=0, **env_args)
    actor, critic, _, _ = ddpg_networks(env, recurrent=cfg.recurrent, **dataclasses.asdict(cfg.model))
    explore = exploration_module(
        x.kind, env.action_spec_unbatched, sigma_init=x.sigma_init, sigma_end=x.sigma_end, annealing_frames=10**6
    )
    policy = TensorDictSequential(actor, *([critic.trunk] if critic.trunk is not None else []), explore)
    worker_env = WorkerEnv(
        cfg.scenario, cfg.env.num_envs, seed=0, primers=tuple(make_primers(actor, critic)), **env_args
    )
    batch = cfg.collector.frames_per_batch
    t0 = time.perf_counter()
    collector = make_collector(
        env,
        policy,
        worker_env=worker_env,
        workers=workers,
        backend=backend,
        generator=torch.Generator().manual_seed(0),
        frames_per_batch=batch,
        total_frames=batch + frames,
    )
    n, t_first = 0, None
    try:
        for data in merged_batches(collector):
            if t_first is None:
                t_first = time.perf_counter()
            else:
                n += data.numel()
            explore.step(data.numel())
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    return t_first - t0, n / (time.perf_counter() - t_first)


def train_fps(recipe: str, backend: str, workers: int, frames: int) -> float:
    """Frames/s of the training loop of a short ``plume-rl train`` run with this collector (no pretraining)."""
    from plume_rl.training.runner import train

    over = [
        f"collector.workers={workers}",
        f"collector.backend={backend}",
        f"collector.total_frames={frames}",
        "eval.every_frames=0",
        "eval.keep_best=false",
        "eval.episodes=100",
    ]
    with tempfile.TemporaryDirectory() as root:
        _, summary = train(recipe, over, root=root)
    return summary["training"]["frames_per_s"]


def main() -> None:
    """Runs every set-up ``--repeats`` times and prints each figure and the medians."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipe", default="lstm_ddpg")
    ap.add_argument("--backends", nargs="+", default=["local", "ray"], choices=["local", "ray"])
    ap.add_argument("--workers", nargs="+", type=int, default=[1, 2, 4])
    ap.add_argument("--frames", type=int, default=32768, help="frames timed per collector, after its first batch")
    ap.add_argument("--train-frames", type=int, default=0, help="frames of a short training run per set-up (0: none)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    os.environ.setdefault("RL_WARNINGS", "False")
    cores = os.cpu_count() or 1
    torch.set_num_threads(cores)
    print(f"{args.recipe}, {cores} cores, torch {torch.__version__}; medians of {args.repeats} repeats", flush=True)
    for backend in args.backends:
        for workers in args.workers:
            runs = [collect(args.recipe, backend, workers, args.frames) for _ in range(args.repeats)]
            start = statistics.median(r[0] for r in runs)
            fps = statistics.median(r[1] for r in runs)
            each = ", ".join(f"{r[1]:.0f}" for r in runs)
            line = f"{backend:<5} x{workers}: start {start:5.1f} s  collect {fps:6.0f} frames/s ({each})"
            if args.train_frames:
                trains = [train_fps(args.recipe, backend, workers, args.train_frames) for _ in range(args.repeats)]
                line += f"  train {statistics.median(trains):5.0f} frames/s ({', '.join(f'{t:.0f}' for t in trains)})"
            print(line, flush=True)


if __name__ == "__main__":
    main()
