"""Statistics of a fluctuating plume, as pure functions of sampled concentrations (NumPy arrays).

The inputs come from :mod:`plume_rl.analysis.sampling`: a line across the mean flow read at every frame, ``(T, M)``,
or sensor series along paths, ``(P, K)``. NaN marks a sample off the grid or off the record and is left out.
Detection means a concentration strictly above the threshold, as the env's sensor counts it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CrossSection",
    "PathDetections",
    "cross_section",
    "integral_time",
    "path_detections",
    "runs",
]


@dataclass(frozen=True)
class CrossSection:
    """The plume on one line across the mean flow (see :func:`cross_section`); lengths in m, times in s.

    Attributes:
        crosswind: Crosswind offsets of the line's samples, ``(M,)``.
        mean: Time-mean concentration at each offset, ``(M,)``.
        intermittency: Share of frames above the threshold at each offset, ``(M,)``.
        centre: Crosswind offset of the time-mean centreline (centroid of ``mean``).
        width: Crosswind width of the time-mean plume (standard deviation of the ``mean`` profile about ``centre``).
        peak: Time-mean concentration on the centreline.
        axis_intermittency: Share of frames above the threshold on the centreline.
        intensity: Fluctuation intensity on the centreline (standard deviation over mean of the concentration).
        axis_samples: The centreline's concentration at every frame, ``(T,)``, for its PDF.
        instantaneous_width: Mean over frames of the instantaneous profile's standard deviation about its centroid.
        meander: Root-mean-square offset of the instantaneous centroid from ``centre`` (the meander amplitude).
        meander_time: Integral time scale of the instantaneous centroid (mean over the records).
        whiffs: Durations of the centreline's detections (complete runs above threshold).
        blanks: Durations of the centreline's gaps between detections (complete runs).
    """

    crosswind: np.ndarray
    mean: np.ndarray
    intermittency: np.ndarray
    centre: float
    width: float
    peak: float
    axis_intermittency: float
    intensity: float
    axis_samples: np.ndarray
    instantaneous_width: float
    meander: float
    meander_time: float
    whiffs: np.ndarray
    blanks: np.ndarray


@dataclass(frozen=True)
class PathDetections:
    """What sensors moving straight upflow from the start region see (see :func:`path_detections`); times in s.

    Attributes:
        paths: Paths measured.
        detected: Share of paths with at least one detection.
        first_detection: Times from the start to each detecting path's first detection.
        fraction: Share of all path samples above threshold.
        whiffs: Durations of the detections along the paths (complete runs).
        blanks: Durations of the gaps between detections along the paths (complete runs).
    """

    paths: int
    detected: float
    first_detection: np.ndarray
    fraction: float
    whiffs: np.ndarray
    blanks: np.ndarray


def runs(above: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lengths (in samples) of the complete runs of ``True`` and of ``False`` in a 1-D series.

    A run that touches either end of the series is censored (its true length is unknown) and left out.

    Returns:
        ``(on, off)``: the lengths of the inner runs of ``True`` and of ``False``.
    """
    a = np.asarray(above, dtype=bool).reshape(-1)
    if a.size < 3:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    edges = np.flatnonzero(a[1:] != a[:-1]) + 1  # where a new run starts
    if edges.size < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    lengths = np.diff(edges)  # the runs between two changes: none touches an end
    values = a[edges[:-1]]
    return lengths[values], lengths[~values]


def integral_time(series: np.ndarray, dt: float) -> float:
    """Integral time scale (s) of a series: its autocorrelation integrated up to the first zero crossing.

    The autocorrelation at lag ``k`` is the mean product of the centred series over the ``T - k`` overlapping
    pairs, over the variance; the integral is the trapezoid rule at spacing ``dt``. NaN for a constant series or one
    of fewer than 4 samples; if the autocorrelation never crosses zero, it is integrated over every lag up to ``T / 2``
    (a lower bound).
    """
    x = np.asarray(series, float)
    if x.size < 4:
        return float("nan")
    x = x - x.mean()
    var = float(np.mean(x * x))
    if not var > 0:
        return float("nan")
    lags = x.size // 2
    r = np.array([np.mean(x[: x.size - k] * x[k:]) / var for k in range(lags + 1)])
    below = np.flatnonzero(r <= 0)
    if below.size:  # integrate up to the zero crossing between lags k - 1 and k (linear in between)
        k = int(below[0])
        frac = r[k - 1] / (r[k - 1] - r[k])
        return float(dt * (np.trapezoid(r[:k]) + 0.5 * r[k - 1] * frac))
    return float(dt * np.trapezoid(r))


def cross_section(
    c: np.ndarray | Sequence[np.ndarray], crosswind: np.ndarray, threshold: float, dt: float
) -> CrossSection:
    """The statistics of one line across the mean flow, pooled over one or more records of it.

    Args:
        c: Concentration at every frame and offset, ``(T, M)``, or a list of such records (plumes measured in their
            own frames): the profiles pool every frame, the meander and whiff statistics each record's own series.
            Offsets off the grid (NaN) in any record are left out.
        crosswind: The offsets (m), ``(M,)``, increasing.
        threshold: Detection threshold (concentration).
        dt: Time between frames (s).
    """
    segments = [np.asarray(c, float)] if isinstance(c, np.ndarray) else [np.asarray(s, float) for s in c]
    keep = ~np.any(np.stack([np.isnan(s).all(axis=0) for s in segments]), axis=0)
    segments = [np.nan_to_num(s[:, keep]) for s in segments]
    y = np.asarray(crosswind, float)[keep]
    pooled = np.concatenate(segments, axis=0)
    mean = pooled.mean(axis=0)
    inter = (pooled > threshold).mean(axis=0)
    nan = float("nan")
    total = float(mean.sum())
    if y.size < 2 or not total > 0:
        empty = np.zeros(0)
        zeros = np.zeros(pooled.shape[0])
        return CrossSection(y, mean, inter, nan, nan, 0.0, 0.0, nan, zeros, nan, nan, nan, empty, empty)
    centre = float((y * mean).sum() / total)
    width = float(np.sqrt(((y - centre) ** 2 * mean).sum() / total))
    axis = int(np.argmin(np.abs(y - centre)))
    on_axis = pooled[:, axis]
    intensity = float(on_axis.std() / on_axis.mean()) if on_axis.mean() > 0 else nan
    offsets, widths, times, whiffs, blanks = [], [], [], [], []
    for seg in segments:
        mass = seg.sum(axis=1)
        seen = mass > 0
        if seen.sum() >= 2:
            yc = (seg[seen] * y).sum(axis=1) / mass[seen]
            offsets.append(yc - centre)
            widths.append(np.sqrt((seg[seen] * (y[None, :] - yc[:, None]) ** 2).sum(axis=1) / mass[seen]))
            # frames with no plume on the line take the centroid interpolated between their neighbours
            times.append(integral_time(np.interp(np.arange(seg.shape[0]), np.flatnonzero(seen), yc), dt))
        on, off = runs(seg[:, axis] > threshold)
        whiffs.append(on)
        blanks.append(off)
    return CrossSection(
        crosswind=y,
        mean=mean,
        intermittency=inter,
        centre=centre,
        width=width,
        peak=float(np.interp(centre, y, mean)),
        axis_intermittency=float(np.interp(centre, y, inter)),
        intensity=intensity,
        axis_samples=on_axis,
        instantaneous_width=float(np.concatenate(widths).mean()) if widths else nan,
        meander=float(np.sqrt(np.mean(np.concatenate(offsets) ** 2))) if offsets else nan,
        meander_time=float(np.nanmean(times)) if times and not np.all(np.isnan(times)) else nan,
        whiffs=np.concatenate(whiffs) * dt,
        blanks=np.concatenate(blanks) * dt,
    )


def path_detections(series: Sequence[np.ndarray] | np.ndarray, threshold: float, dt: float) -> PathDetections:
    """Detection statistics of sensor paths, each a 1-D series of concentrations one ``dt`` apart.

    A path ends at its first NaN (it left the grid or the record); a path with no sample is left out.
    """
    first, on, off = [], [], []
    hits = samples = detected = paths = 0
    for s in series:
        s = np.asarray(s, float)
        end = np.flatnonzero(np.isnan(s))
        s = s[: end[0]] if end.size else s
        if s.size == 0:
            continue
        paths += 1
        above = s > threshold
        hits, samples = hits + int(above.sum()), samples + above.size
        if above.any():
            detected += 1
            first.append(float(np.argmax(above)) * dt)
        w, b = runs(above)
        on.append(w)
        off.append(b)
    cat = lambda xs: np.concatenate(xs) * dt if xs else np.zeros(0)  # noqa: E731
    return PathDetections(
        paths=paths,
        detected=detected / paths if paths else float("nan"),
        first_detection=np.array(first),
        fraction=hits / samples if samples else float("nan"),
        whiffs=cat(on),
        blanks=cat(off),
    )
