"""Rectangular regions and bilinear interpolation on regular grids.

The interpolation uses ``torch.gather`` on the flattened grid rather than ``F.grid_sample``: it is as fast eagerly and
compiles into one fused kernel under ``torch.compile`` (see the project's perf notes).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["Rect", "bilinear", "cell_table", "interpolate_cells"]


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
    if points.shape[1] * 4 >= (ny - 1) * (nx - 1):  # many points per grid: tabulate the cells once
        return interpolate_cells(cell_table(field), points, origin, spacing, field.shape[-2:])
    # Few points (e.g. one per vehicle): gather the four corners of each point's cell directly, with few ops.
    lim = _limits(nx, ny, origin, spacing, points)
    q = (points - lim[0]).div_(lim[1]).clamp_(lim[2], lim[3])  # grid coordinates, clamped to the grid
    cell = q.floor().clamp_(max=lim[4])  # (B, P, 2) lower-left node, at most (nx - 2, ny - 2)
    w = q.sub_(cell)  # (B, P, 2) position in the cell
    base = torch.matmul(cell, lim[5]).long()  # (B, P) flat index of the lower-left node (exact: small integers)
    idx = (base.unsqueeze(-1) + lim[6]).view(b, 1, -1).expand(b, c, -1)  # (B, C, 4P)
    vals = field.reshape(b, c, ny * nx).gather(2, idx).view(b, c, -1, 4)  # corners 00, 01, 10, 11
    ax = torch.stack([1.0 - w, w], dim=-2)  # (B, P, 2, 2): [1 - wx, 1 - wy], [wx, wy]
    wts = (ax[..., :, None, 1] * ax[..., None, :, 0]).reshape(b, 1, -1, 4)  # (1-wy)(1-wx), (1-wy)wx, wy(1-wx), wy wx
    return vals.mul_(wts).sum(-1).transpose(1, 2)


_LIMITS: dict[tuple, tuple[torch.Tensor, ...]] = {}


def _limits(
    nx: int, ny: int, origin: tuple[float, float], spacing: tuple[float, float], points: torch.Tensor
) -> tuple[torch.Tensor, ...]:
    """Constant tensors of the few-points path of :func:`bilinear`, cached per grid, dtype and device."""
    key = (nx, ny, tuple(origin), tuple(spacing), points.dtype, points.device)
    lim = _LIMITS.get(key)
    if lim is None:
        t = {"dtype": points.dtype, "device": points.device}
        lim = (
            torch.tensor(origin, **t),
            torch.tensor(spacing, **t),
            torch.zeros(2, **t),
            torch.tensor([nx - 1.0, ny - 1.0], **t),
            torch.tensor([nx - 2.0, ny - 2.0], **t),
            torch.tensor([1.0, float(nx)], **t),
            torch.tensor([0, 1, nx, nx + 1], device=points.device),
        )
        _LIMITS[key] = lim
    return lim


def cell_table(field: torch.Tensor) -> torch.Tensor:
    """Per-cell coefficients of the bilinear interpolant, shape ``(4, C, B, (ny - 1) * (nx - 1))``.

    In cell ``(j, i)`` with local coordinates ``(wx, wy)`` in ``[0, 1]²`` the interpolant is
    ``a + gx wx + (gy + gxy wx) wy`` with ``a = f00``, ``gx = f01 - f00``, ``gy = f10 - f00`` and
    ``gxy = f11 - f10 - f01 + f00``; the four coefficients are the leading dimension.

    Args:
        field: Grid values, shape ``(B, C, ny, nx)`` with ``nx, ny >= 2``.
    """
    b, c, ny, nx = field.shape
    f00, f01 = field[:, :, :-1, :-1], field[:, :, :-1, 1:]
    f10, f11 = field[:, :, 1:, :-1], field[:, :, 1:, 1:]
    gx = f01 - f00
    table = torch.stack([f00, gx, f10 - f00, (f11 - f10) - gx])  # (4, B, C, ny-1, nx-1)
    return table.transpose(1, 2).reshape(4, c, b, (ny - 1) * (nx - 1))


def interpolate_cells(
    table: torch.Tensor,
    points: torch.Tensor,
    origin: tuple[float, float],
    spacing: tuple[float, float],
    shape: tuple[int, int] | torch.Size,
) -> torch.Tensor:
    """Evaluates a :func:`cell_table` at query points ``(B, P, 2)``, shape ``(B, P, C)`` (see :func:`bilinear`).

    The work per point is one gather of the cell's coefficients and three multiply-adds per channel, on
    planar ``(C, B * P)`` arrays (contiguous inner dimension, so they vectorise eagerly too).
    """
    ny, nx = shape
    _, c, b, cells = table.shape
    p = points.shape[1]
    fx = ((points[..., 0] - origin[0]) / spacing[0]).clamp(0.0, nx - 1.0)
    fy = ((points[..., 1] - origin[1]) / spacing[1]).clamp(0.0, ny - 1.0)
    i0 = fx.floor().clamp(max=nx - 2)
    j0 = fy.floor().clamp(max=ny - 2)
    wx = (fx - i0).reshape(1, b * p)
    wy = (fy - j0).reshape(1, b * p)
    cell = torch.add(i0, j0, alpha=nx - 1).long()  # (B, P); exact: grids have far fewer than 2**24 cells
    if b > 1:
        cell = cell + torch.arange(0, b * cells, cells, device=cell.device).unsqueeze(-1)
    coef = table.reshape(4 * c, b * cells).index_select(1, cell.reshape(-1)).view(4, c, b * p)
    a, gx, gy, gxy = coef.unbind(0)  # (C, B * P) each
    out = torch.addcmul(a, gx, wx).addcmul_(torch.addcmul(gy, gxy, wx), wy)
    return out.view(c, b, p).permute(1, 2, 0)
