"""The numbers of an evaluation and of a training run's episode log (``docs/evaluation.md`` defines each one)."""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Sequence

import numpy as np

from plume_rl.config import check
from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.evaluation.rollout import EpisodeRecord
from plume_rl.runs.logs import read_training_log

__all__ = [
    "binomial_standard_error",
    "convergence_from_log",
    "convergent_episode",
    "episodes_to_success",
    "moving_average",
    "summarize",
    "wilson_interval",
]

#: Two-sided 95 % standard-normal quantile.
_Z95: float = 1.959963984540054
_NAN = float("nan")


def wilson_interval(successes: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    ``(p̂ + z²/2n ± z·sqrt(p̂(1-p̂)/n + z²/4n²)) / (1 + z²/n)`` with ``p̂ = successes / n``.

    Args:
        successes: Number of successes.
        n: Number of trials (> 0).
        z: Standard-normal quantile (default: 95 % two-sided).

    Returns:
        ``(low, high)``, within ``[0, 1]``.
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"wilson_interval needs 0 <= successes <= n and n >= 1, got successes={successes}, n={n}")
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    low = 0.0 if successes == 0 else max(0.0, centre - half)  # exact bounds at the edges, free of rounding
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def binomial_standard_error(successes: int, n: int) -> float:
    """Standard error of a success rate, ``sqrt(p̃ (1 − p̃) / n)`` with ``p̃ = (successes + 1) / (n + 2)``.

    The add-one (Laplace) estimate keeps the error above 0 at 0 or ``n`` successes, where the plain ``p̂`` would call a
    rate of 1000 / 1000 exact.

    Args:
        successes: Number of successes.
        n: Number of trials (> 0).
    """
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"binomial_standard_error needs 0 <= successes <= n and n >= 1, got {successes}, {n}")
    p = (successes + 1) / (n + 2)
    return math.sqrt(p * (1 - p) / n)


def _quantile(values: list[float], q: float) -> float:
    return float(np.quantile(np.asarray(values, dtype=float), q)) if values else _NAN


def summarize(records: Sequence[EpisodeRecord]) -> dict[str, float]:
    """The metrics of a list of episodes (every one defined in ``docs/evaluation.md``).

    Keys: ``episodes``; ``found``, ``lost``, ``out``, ``timeout`` (counts) and ``frac_<outcome>``;
    ``success_rate`` with ``success_ci_low`` / ``success_ci_high`` (Wilson 95 %); ``min_reward``, ``max_reward``,
    ``mean_reward``; ``mean_steps``, ``mean_steps_found``; ``reward_per_step`` (``mean_reward / mean_steps``, as in
    Table I); ``path_efficiency_mean`` / ``_median`` and ``time_to_source_median`` / ``_q1`` / ``_q3`` / ``_p90`` (s)
    over the found episodes (linear-interpolated quantiles; NaN without found episodes or path data).

    Args:
        records: The episodes (at least one).

    Returns:
        The metrics, all as floats.
    """
    n = len(records)
    if n == 0:
        raise ValueError("summarize needs at least one episode")
    counts = Counter(r.outcome for r in records)
    found = [r for r in records if r.outcome == "found"]
    rewards = [r.reward for r in records]
    lo, hi = wilson_interval(counts["found"], n)
    s: dict[str, float] = {"episodes": float(n)}
    for o in OUTCOMES[1:]:
        s[o] = float(counts[o])
    s["success_rate"] = counts["found"] / n
    s["success_ci_low"], s["success_ci_high"] = lo, hi
    for o in OUTCOMES[1:]:
        s[f"frac_{o}"] = counts[o] / n
    s["min_reward"] = float(min(rewards))
    s["max_reward"] = float(max(rewards))
    s["mean_reward"] = math.fsum(rewards) / n
    s["mean_steps"] = sum(r.steps for r in records) / n
    s["mean_steps_found"] = sum(r.steps for r in found) / len(found) if found else _NAN
    s["reward_per_step"] = s["mean_reward"] / s["mean_steps"] if s["mean_steps"] > 0 else _NAN
    eff = [r.path_efficiency for r in found if not math.isnan(r.path_efficiency)]
    s["path_efficiency_mean"] = math.fsum(eff) / len(eff) if eff else _NAN
    s["path_efficiency_median"] = _quantile(eff, 0.5)
    tts = [r.time_to_source for r in found if not math.isnan(r.time_to_source)]
    for key, q in (("median", 0.5), ("q1", 0.25), ("q3", 0.75), ("p90", 0.9)):
        s[f"time_to_source_{key}"] = _quantile(tts, q)
    return s


def convergent_episode(success: Sequence[float | bool], *, window: int = 50, band: float = 0.05) -> int | None:
    """The episode after which a training run's success rate stays within ``band`` of its final value.

    With ``x_1, ..., x_T`` the per-episode successes (1 found, 0 not; fractions allowed), the moving success rate
    ``m_t = (x_{t-window+1} + ... + x_t) / window`` is defined for ``t >= window`` and the final rate is
    ``f = m_T``. The convergent episode is the smallest ``t >= window`` such that ``|m_{t'} - f| <= band`` for every
    ``t'`` in ``[t, T]`` (1-based episode count). It always exists when ``T >= window`` (``t = T`` qualifies); a
    result of ``T`` means the run had not settled by its end, and a dip out of the band after an early plateau
    moves the answer past the dip.

    Args:
        success: Per-episode success, in training order.
        window: Episodes in the moving window (>= 1).
        band: Allowed distance from the final rate (>= 0), as a fraction (0.05 = 5 points).

    Returns:
        The convergent episode, or ``None`` when there are fewer than ``window`` episodes.
    """
    check("window", window, ge=1, integer=True)
    if not band >= 0:
        raise ValueError(f"band must be >= 0, got {band!r}")
    x = np.asarray([float(v) for v in success], dtype=np.float64)
    if x.size and not np.isfinite(x).all():
        raise ValueError("success values must be finite")
    t_max = x.size
    if t_max < window:
        return None
    c = np.concatenate([[0.0], np.cumsum(x)])
    m = (c[window:] - c[:-window]) / window  # m[i] is m_t for t = window + i
    off = np.abs(m - m[-1]) > band + 1e-9  # tolerance for the rounding of the sums
    if not off.any():
        return window
    return window + int(np.flatnonzero(off)[-1]) + 1


def episodes_to_success(success: Sequence[float | bool], level: float, *, window: int = 100) -> int | None:
    """The first episode at which a training run's moving success rate reaches ``level``.

    With the moving rate ``m_t`` of :func:`convergent_episode` over ``window`` episodes, the answer is the smallest
    ``t >= window`` with ``m_t >= level``. Unlike :func:`convergent_episode` it does not ask the rate to stay there:
    over thousands of short episodes a 50-episode window leaves any ±5-point band by chance (its standard error at
    90 % success is 4.2 points), so the convergent episode of a long run lands near its end.

    Args:
        success: Per-episode success, in training order.
        level: The success rate to reach, in ``[0, 1]``.
        window: Episodes in the moving window (>= 1).

    Returns:
        The episode, or ``None`` when the rate never reaches ``level`` (or there are fewer than ``window`` episodes).
    """
    check("window", window, ge=1, integer=True)
    if not 0 <= level <= 1:
        raise ValueError(f"level must be in [0, 1], got {level!r}")
    x = np.asarray([float(v) for v in success], dtype=np.float64)
    if x.size < window:
        return None
    c = np.concatenate([[0.0], np.cumsum(x)])
    m = (c[window:] - c[:-window]) / window
    hit = np.flatnonzero(m >= level - 1e-9)
    return window + int(hit[0]) if hit.size else None


def convergence_from_log(path: str | os.PathLike, window: int = 50, band: float = 0.05) -> int | None:
    """:func:`convergent_episode` of the successes in a training log (:func:`~plume_rl.runs.logs.read_training_log`)."""
    return convergent_episode(read_training_log(path).success, window=window, band=band)


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` values (fewer at the start), as plotted in learning curves."""
    c = np.concatenate([[0.0], np.cumsum(x, dtype=float)])
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)
