"""Where a recorded plume is read: the frame of the time-mean flow, lines across it, and sensor paths through time.

Every statistic of :mod:`plume_rl.analysis` is measured in the frame of the time-mean flow: the ``downstream`` axis
points along the recording's mean velocity (the mean of ``u`` and ``v`` over every node and frame) from the source,
``crosswind`` to its left. Concentrations are read from the frames by bilinear interpolation in space, at the frame
times only (no interpolation in time); a point outside the grid reads NaN, and the statistics leave it out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plume_rl.physics import Recording

__all__ = ["MeanFlowFrame", "along_path", "across_line", "on_grid", "sample"]


@dataclass(frozen=True)
class MeanFlowFrame:
    """The source and the direction of the time-mean flow of one recording.

    Attributes:
        source: Source position ``(x, y)`` (m).
        direction: Unit vector of the time-mean flow.
        speed: Magnitude of the time-mean flow (m/s).
    """

    source: tuple[float, float]
    direction: tuple[float, float]
    speed: float

    @classmethod
    def of(cls, rec: Recording) -> MeanFlowFrame:
        """The frame of ``rec``'s mean flow; a ``ValueError`` if it has no concentration or no mean flow."""
        if rec.c is None or rec.source is None:
            raise ValueError("plume statistics need a recording with a concentration 'c' and a 'source'")
        mean = np.array([float(np.mean(rec.u)), float(np.mean(rec.v))])
        speed = float(np.hypot(*mean))
        if not speed > 1e-9:
            raise ValueError("the recording's time-mean flow is zero: it has no downstream direction")
        d = mean / speed
        return cls(
            source=(float(rec.source[0]), float(rec.source[1])), direction=(float(d[0]), float(d[1])), speed=speed
        )

    def to_world(self, downstream: np.ndarray, crosswind: np.ndarray) -> np.ndarray:
        """World positions ``(..., 2)`` (m) of frame coordinates ``downstream`` and ``crosswind`` (m), broadcast."""
        ex, ey = self.direction
        s, n = np.broadcast_arrays(np.asarray(downstream, float), np.asarray(crosswind, float))
        return np.stack([self.source[0] + s * ex - n * ey, self.source[1] + s * ey + n * ex], axis=-1)


def sample(rec: Recording, frames: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Concentration of frames ``frames`` at world points ``points``, bilinear in space; NaN outside the grid.

    Args:
        rec: A recording with a concentration.
        frames: Frame indices, any integer shape ``S``.
        points: World positions (m), shape ``S + (2,)`` (or broadcastable to it).

    Returns:
        Concentrations of shape ``S``.
    """
    assert rec.c is not None
    _, ny, nx = rec.c.shape
    frames = np.asarray(frames, dtype=np.int64)
    points = np.broadcast_to(np.asarray(points, float), frames.shape + (2,))
    fx, fy = _grid_coordinates(rec, points)
    inside = on_grid(rec, points)
    i0 = np.clip(np.floor(fx), 0, nx - 2).astype(np.int64)
    j0 = np.clip(np.floor(fy), 0, ny - 2).astype(np.int64)
    wx, wy = np.clip(fx - i0, 0.0, 1.0), np.clip(fy - j0, 0.0, 1.0)
    c = rec.c
    out = (
        c[frames, j0, i0] * (1 - wx) * (1 - wy)
        + c[frames, j0, i0 + 1] * wx * (1 - wy)
        + c[frames, j0 + 1, i0] * (1 - wx) * wy
        + c[frames, j0 + 1, i0 + 1] * wx * wy
    )
    return np.where(inside, out, np.nan)


def on_grid(rec: Recording, points: np.ndarray) -> np.ndarray:
    """Whether world points ``(..., 2)`` (m) lie on the recording's grid (where :func:`sample` reads a number)."""
    _, ny, nx = rec.u.shape
    fx, fy = _grid_coordinates(rec, points)
    return (fx >= 0) & (fx <= nx - 1) & (fy >= 0) & (fy <= ny - 1)


def _grid_coordinates(rec: Recording, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fractional node indices ``(i, j)`` of world points ``(..., 2)``."""
    return (points[..., 0] - rec.origin[0]) / rec.spacing[0], (points[..., 1] - rec.origin[1]) / rec.spacing[1]


def across_line(rec: Recording, frame: MeanFlowFrame, downstream: float, crosswind: np.ndarray) -> np.ndarray:
    """Every frame's concentration on a line across the mean flow ``downstream`` m from the source, ``(T, M)``."""
    assert rec.c is not None
    t = np.arange(rec.c.shape[0])[:, None]
    pts = frame.to_world(np.full_like(crosswind, downstream, dtype=float), crosswind)
    return sample(rec, np.broadcast_to(t, (t.shape[0], len(crosswind))), pts[None, :, :])


def along_path(
    rec: Recording,
    frame: MeanFlowFrame,
    downstream: np.ndarray,
    crosswind: np.ndarray,
    speed: float,
    steps: int,
    start_frames: np.ndarray,
) -> np.ndarray:
    """What sensors moving straight upflow see: ``(P, steps + 1)`` concentrations, NaN once off the record.

    Sensor ``p`` starts at frame coordinates ``(downstream[p], crosswind[p])`` at frame ``start_frames[p]`` and
    moves against the mean flow at ``speed`` (m/s), one frame (``rec.dt`` s) per step; it stops once it has passed
    the source's crosswind line (downstream < 0), the end of the record or the grid's edge (NaN from there).
    """
    assert rec.c is not None
    k = np.arange(steps + 1)
    s = np.asarray(downstream, float)[:, None] - speed * rec.dt * k[None, :]
    n = np.broadcast_to(np.asarray(crosswind, float)[:, None], s.shape)
    t = np.asarray(start_frames, np.int64)[:, None] + k[None, :]
    on_record = (t < rec.c.shape[0]) & (s >= 0)
    out = sample(rec, np.minimum(t, rec.c.shape[0] - 1), frame.to_world(s, n))
    return np.where(on_record, out, np.nan)
