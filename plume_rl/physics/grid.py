"""Rectangular regions and bilinear interpolation on regular grids.

The interpolation uses ``torch.gather`` on the flattened grid rather than ``F.grid_sample``: it is as fast eagerly and
compiles into one fused kernel under ``torch.compile`` (see the project's perf notes).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Rect", "bilinear"]


@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle.

    Attributes:
        x_min: Left edge (m).
        x_max: Right edge (m).
        y_min: Bottom edge (m).
        y_max: Top edge (m).
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def __post_init__(self) -> None:
        if not (self.x_max > self.x_min and self.y_max > self.y_min):
            raise ValueError(f"Rect needs x_max > x_min and y_max > y_min, got {self}")

    @property
    def width(self) -> float:
        """Extent along x (m)."""
        return self.x_max - self.x_min

    @property
    def height(self) -> float:
        """Extent along y (m)."""
        return self.y_max - self.y_min

    def contains(self, points: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
        """Whether points lie inside the rectangle grown by ``margin``.

        Args:
            points: Positions (m), shape ``(..., 2)``.
            margin: Distance the rectangle is grown by on every side (m).

        Returns:
            Boolean tensor of shape ``(...)``.
        """
        x, y = points[..., 0], points[..., 1]
        return (
            (x >= self.x_min - margin)
            & (x <= self.x_max + margin)
            & (y >= self.y_min - margin)
            & (y <= self.y_max + margin)
        )


def bilinear(
    field: torch.Tensor, points: torch.Tensor, origin: tuple[float, float], spacing: tuple[float, float]
) -> torch.Tensor:
    """Bilinear interpolation of batched grid fields at batched query points.

    Points outside the grid take the value at the nearest grid edge (constant extrapolation).

    Args:
        field: Grid values, shape ``(B, C, ny, nx)``; node ``(j, i)`` sits at
            ``(origin[0] + i * spacing[0], origin[1] + j * spacing[1])``.
        points: Query positions (m), shape ``(B, P, 2)``.
        origin: Position of node ``(0, 0)`` (m).
        spacing: Node spacing ``(dx, dy)`` (m).

    Returns:
        Interpolated values, shape ``(B, P, C)``.
    """
    b, c, ny, nx = field.shape
    fx = ((points[..., 0] - origin[0]) / spacing[0]).clamp(0.0, nx - 1.0)
    fy = ((points[..., 1] - origin[1]) / spacing[1]).clamp(0.0, ny - 1.0)
    i0 = fx.floor().clamp(max=nx - 2).long()
    j0 = fy.floor().clamp(max=ny - 2).long()
    wx = (fx - i0).unsqueeze(1)
    wy = (fy - j0).unsqueeze(1)
    flat = field.reshape(b, c, ny * nx)
    base = (j0 * nx + i0).unsqueeze(1).expand(b, c, -1)
    f00 = flat.gather(2, base)
    f01 = flat.gather(2, base + 1)
    f10 = flat.gather(2, base + nx)
    f11 = flat.gather(2, base + nx + 1)
    out = (f00 * (1 - wx) + f01 * wx) * (1 - wy) + (f10 * (1 - wx) + f11 * wx) * wy
    return out.transpose(1, 2)
