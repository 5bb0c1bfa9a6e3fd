"""plume-rl's plume core against pompy, in the same process: live filament-steps/s over pompy's puff-steps/s.

pompy (Graham 2018, PyPI 0.1.1) is the reference Python implementation of Farrell et al.'s puff model that plume-rl's
filament model follows. It steps one plume, one puff at a time. This script times, in one process and one after the
other:

* pompy's ``PlumeModel.update`` (its default wind model and region, 10 puffs/s, up to 1,000 puffs, ``dt`` 0.1 s), in
  puff-steps/s, each step counting the puffs alive after it;
* plume-rl's plume core on ``--plumes`` plumes of ``paper`` (eager, and fused when Numba is installed), in live
  filament-steps/s (the ring slots holding a filament, as pompy counts its live puffs).

Needs ``pip install scipy pompy`` (benchmark only; neither is a plume-rl dependency). pompy 0.1.1 does not run on
NumPy 2 as shipped (``WindModel.velocity_at_pos`` calls ``float()`` on a 1 x 1 array); the script patches that one
method with ``.item()``, which changes nothing else. Example::

    python benchmarks/pompy_ratio.py --plumes 1024 --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

import plume_rl

TARGET_RATIO = 1000.0  # issue 13


def pompy_rate(steps: int, repeats: int, seed: int = 0) -> tuple[float, float]:
    """Median puff-steps/s of pompy's plume model and its mean live puff count."""
    from pompy import models

    def velocity_at_pos(self, x, y):  # pompy 0.1.1 on NumPy 2: float() of a (1, 1) array raises
        if not self._interp_set:
            self._set_interpolators()
        return np.array([self._interp_u(x, y).item(), self._interp_v(x, y).item()])

    models.WindModel.velocity_at_pos = velocity_at_pos
    rng = np.random.RandomState(seed)
    wind = models.WindModel(rng=rng)
    plume = models.PlumeModel(wind_model=wind, rng=rng, init_num_puffs=500)
    dt = 0.1
    for _ in range(100):  # towards the steady puff count
        wind.update(dt)
        plume.update(dt)
    rates, counts = [], []
    for _ in range(repeats):
        puffs, t0 = 0, time.perf_counter()
        for _ in range(steps):
            wind.update(dt)
            plume.update(dt)
            puffs += len(plume.puffs)
        rates.append(puffs / (time.perf_counter() - t0))
        counts.append(puffs / steps)
    return statistics.median(rates), statistics.mean(counts)


def core_rate(plumes: int, steps: int, repeats: int, fused: bool) -> tuple[float, float]:
    """Median live filament-steps/s of plume-rl's plume model on ``plumes`` plumes of ``paper``, and the live share."""
    model = plume_rl.make_env("paper", num_envs=1, seed=0, plume={"fused": fused}).model
    dt = 1.0
    gen = torch.Generator().manual_seed(1)
    src = torch.rand(plumes, 2, generator=gen) * 20 + torch.tensor([20.0, 40.0])
    rates, live = [], []
    with torch.inference_mode():
        state = model.reset(plumes, dt=dt, generator=gen, device=torch.device("cpu"), source=src, spin_up=True)
        for _ in range(3):
            state = model.step(state, dt, generator=gen)
        for _ in range(repeats):
            n, t0 = 0, time.perf_counter()
            for _ in range(steps):
                state = model.step(state, dt, generator=gen)
                n += int(state["active"].sum())
            rates.append(n / (time.perf_counter() - t0))
            live.append(n / (steps * state["active"].numel()))
    return statistics.median(rates), statistics.mean(live)


def main(argv: list[str] | None = None) -> None:
    """Times both and prints the ratio against issue 13's target."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plumes", type=int, default=1024, help="plumes of plume-rl's core (the paper's 1024 vehicles)")
    ap.add_argument("--steps", type=int, default=20, help="steps per timed repeat of plume-rl's core")
    ap.add_argument("--pompy-steps", type=int, default=50, help="steps per timed repeat of pompy")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats (median reported)")
    args = ap.parse_args(argv)
    try:
        import pompy  # noqa: F401
    except ImportError as e:
        raise SystemExit(f"this benchmark needs pompy and scipy: pip install scipy pompy ({e})") from None
    from plume_rl.physics import fused

    p_rate, puffs = pompy_rate(args.pompy_steps, args.repeats)
    print(f"pompy 0.1.1: {p_rate / 1e3:.1f} k puff-steps/s ({puffs:.0f} live puffs, one plume)")
    for use_fused in (False, True) if fused.AVAILABLE else (False,):
        rate, share = core_rate(args.plumes, args.steps, args.repeats, use_fused)
        name = "fused" if use_fused else "eager"
        ratio = rate / p_rate
        verdict = "met" if ratio >= TARGET_RATIO else "missed"
        print(
            f"plume-rl {name}, {args.plumes} plumes: {rate / 1e6:.1f} M live filament-steps/s ({share:.0%} of the "
            f"slots live): ratio {ratio:.0f} (target >= {TARGET_RATIO:.0f}: {verdict})"
        )
    print(f"(medians of {args.repeats} repeats, {torch.get_num_threads()} torch threads, same process)")


if __name__ == "__main__":
    main()
