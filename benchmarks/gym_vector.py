"""Gymnasium vector-env throughput: the batched ``vector_entry_point`` against Gymnasium's ``"sync"`` mode.

Both run ``--num-envs`` vehicles of ``paper`` (one plume each) through ``gymnasium.make_vec``, with random actions:

* ``sync``: ``N`` single :class:`~plume_rl.envs.gym.PlumeTracingGymEnv` stepped one after the other;
* ``vector_entry_point``: one :class:`~plume_rl.envs.gym_vector.PlumeTracingVectorEnv`, one batched TorchRL env.

Each mode is built, reset and stepped ``--warmup`` steps (the spare plumes of the partial resets settle), then timed
over ``--repeats`` runs of ``--steps`` steps; medians, in env-steps/s (one env-step = one vehicle's step).
``--core default`` builds both as a user's plain ``make_vec`` call does (the vector env picks the fused loops where
Numba is installed, the single envs run the eager kernels); ``eager`` and ``fused`` set ``plume.fused`` in both
(like for like). Example::

    python benchmarks/gym_vector.py --num-envs 1024 --repeats 5
    python benchmarks/gym_vector.py --num-envs 16 --core eager
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium
import numpy as np
import torch

import plume_rl
from plume_rl.envs.gym import ENV_ID

TARGET = 50.0  # issue 14: the vector env at >= 50x the sync mode's throughput at N = 1024


def measure(mode: str, n: int, steps: int, repeats: int, warmup: int, core: str) -> tuple[float, float, str]:
    """Median env-steps/s of ``mode``, its build + reset + warm-up time (s) and the plume kernels it ran."""
    t0 = time.perf_counter()
    kwargs = {} if core == "default" else {"plume": {"fused": core == "fused"}}
    envs = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode=mode, **kwargs)
    sc = envs.unwrapped.scenario if mode == "vector_entry_point" else envs.get_attr("scenario")[0]
    ran = "fused" if sc.plume.fused else "eager"
    envs.reset(seed=0)
    rng = np.random.default_rng(0)

    def run(k: int) -> float:
        t = time.perf_counter()
        for _ in range(k):
            envs.step(rng.uniform(-np.pi, np.pi, size=(n, 1)).astype(np.float32))
        return time.perf_counter() - t

    run(warmup)
    ready = time.perf_counter() - t0
    rates = [n * steps / run(steps) for _ in range(repeats)]
    envs.close()
    return statistics.median(rates), ready, ran


def main(argv: list[str] | None = None) -> None:
    """Times both modes and prints the ratio against issue 14's target."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--num-envs", type=int, default=1024, help="vehicles N")
    ap.add_argument("--steps", type=int, default=10, help="steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats (median reported)")
    ap.add_argument("--warmup", type=int, default=100, help="steps before timing (the spare pool settles)")
    ap.add_argument(
        "--core",
        choices=("default", "eager", "fused"),
        default="default",
        help="plume kernels: each mode's default, or plume.fused set alike in both",
    )
    ap.add_argument(
        "--modes",
        nargs="+",
        choices=("vector_entry_point", "sync"),
        default=["vector_entry_point", "sync"],
        help="modes to time (the ratio needs both)",
    )
    args = ap.parse_args(argv)
    assert plume_rl  # registers ENV_ID
    print(f"paper, N = {args.num_envs}, core={args.core}, {torch.get_num_threads()} torch threads")
    rates = {}
    for mode in args.modes:
        rates[mode], ready, ran = measure(mode, args.num_envs, args.steps, args.repeats, args.warmup, args.core)
        print(
            f"{mode:>18}: {rates[mode]:>10,.0f} env-steps/s  ({ran} kernels; build + reset + warm-up {ready:.0f} s)",
            flush=True,
        )
    if len(rates) < 2:
        return
    ratio = rates["vector_entry_point"] / rates["sync"]
    verdict = "met" if ratio >= TARGET else "missed"
    print(f"ratio {ratio:.1f}x (target >= {TARGET:.0f}x at N = 1024: {verdict}); medians of {args.repeats}")


if __name__ == "__main__":
    main()
