"""The block grid of the model-based policies and its local chemical transition operator.

The region is divided into ``m = nx · ny`` equal blocks (Section IV of Hu, Song & Chen 2019), indexed row-major:
``k = iy · nx + ix``. The chemical transition matrix ``A(t) = [a_kl]`` between blocks comes from the flow by the
first-order upwind discretisation of the advection–diffusion equation: in one sub-step ``h`` a block keeps its
chemicals or passes them to one of its four neighbours, with

    a_{k, east} = max(u_k, 0) h / dx + D h / dx²,   a_{k, west} = max(-u_k, 0) h / dx + D h / dx²

(and likewise north/south with ``v_k``, ``dy``), ``a_kk = 1 - Σ`` the rest. Chemicals that leave the region are lost,
so ``A`` is sub-stochastic. ``A`` is stored as a 5-point **stencil** ``(B, 5, ny, nx)`` (stay, east, west, north,
south), never as an ``m × m`` matrix: applying it costs ``O(m)``. An env step of ``dt`` is ``n`` sub-steps,
``A(t) = S^n``, with ``n`` chosen so that every row of ``S`` is a probability distribution (a stability guard:
outflow per sub-step ≤ ``max_outflow``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from plume_rl.physics.grid import Rect

__all__ = ["BlockGrid", "dense_transition", "transition_stencil", "apply_forward", "apply_backward"]


@dataclass(frozen=True)
class BlockGrid:
    """``nx × ny`` equal blocks over a rectangle.

    Attributes:
        region: The rectangle (m).
        nx: Blocks along x.
        ny: Blocks along y.
    """

    region: Rect
    nx: int
    ny: int

    def __post_init__(self) -> None:
        if self.nx < 1 or self.ny < 1:
            raise ValueError(f"BlockGrid needs nx, ny >= 1, got nx={self.nx}, ny={self.ny}")

    @property
    def m(self) -> int:
        """Number of blocks."""
        return self.nx * self.ny

    @property
    def dx(self) -> float:
        """Block width (m)."""
        return self.region.width / self.nx

    @property
    def dy(self) -> float:
        """Block height (m)."""
        return self.region.height / self.ny

    def centers(self, device: torch.device | str = "cpu") -> torch.Tensor:
        """Block centres (m), shape ``(m, 2)``, row-major (``k = iy · nx + ix``)."""
        r = self.region
        xs = r.x_min + (torch.arange(self.nx, device=device, dtype=torch.float32) + 0.5) * self.dx
        ys = r.y_min + (torch.arange(self.ny, device=device, dtype=torch.float32) + 0.5) * self.dy
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        return torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)

    def index(self, points: torch.Tensor) -> torch.Tensor:
        """Block index of points ``(..., 2)`` (m), clamped to the grid, shape ``(...)`` long."""
        r = self.region
        ix = ((points[..., 0] - r.x_min) / self.dx).floor().long().clamp(0, self.nx - 1)
        iy = ((points[..., 1] - r.y_min) / self.dy).floor().long().clamp(0, self.ny - 1)
        return iy * self.nx + ix


def transition_stencil(
    flow: torch.Tensor,
    grid: BlockGrid,
    dt: float,
    diffusivity: float = 0.0,
    *,
    max_outflow: float = 0.9,
) -> tuple[torch.Tensor, int]:
    """The sub-step stencil ``S`` and sub-step count ``n`` with ``A(t) = S^n`` over an env step ``dt``.

    Args:
        flow: Flow velocity per block (m/s), shape ``(B, m, 2)``.
        grid: The block grid.
        dt: Time step (s).
        diffusivity: Chemical diffusivity ``D`` (m²/s), ≥ 0.
        max_outflow: Largest probability of leaving a block in one sub-step (stability guard), in ``(0, 1]``.

    Returns:
        ``(S, n)``: ``S`` of shape ``(B, 5, ny, nx)`` (stay, east, west, north, south) and ``n ≥ 1``.
    """
    if diffusivity < 0:
        raise ValueError(f"diffusivity must be >= 0, got {diffusivity}")
    if not 0 < max_outflow <= 1:
        raise ValueError(f"max_outflow must be in (0, 1], got {max_outflow}")
    b = flow.shape[0]
    u = flow[..., 0].reshape(b, grid.ny, grid.nx)
    v = flow[..., 1].reshape(b, grid.ny, grid.nx)
    dx, dy = grid.dx, grid.dy
    rate = torch.stack(  # per second
        [
            u.clamp_min(0) / dx + diffusivity / dx**2,
            (-u).clamp_min(0) / dx + diffusivity / dx**2,
            v.clamp_min(0) / dy + diffusivity / dy**2,
            (-v).clamp_min(0) / dy + diffusivity / dy**2,
        ],
        dim=1,
    )
    worst = float(rate.sum(1).max()) * dt if rate.numel() else 0.0
    n = max(1, math.ceil(worst / max_outflow - 1e-9))
    move = rate * (dt / n)
    stay = 1.0 - move.sum(1, keepdim=True)
    return torch.cat([stay, move], dim=1), n


def apply_forward(p: torch.Tensor, stencil: torch.Tensor, n: int = 1) -> torch.Tensor:
    """Row-vector product ``p S^n``: where chemicals in ``p`` go (mass leaving the grid is lost).

    Args:
        p: Mass per block, shape ``(B, m)``.
        stencil: ``(B, 5, ny, nx)`` from :func:`transition_stencil`.
        n: Sub-steps.

    Returns:
        Shape ``(B, m)``.
    """
    b, _, ny, nx = stencil.shape
    q = p.reshape(b, ny, nx)
    for _ in range(n):
        moved = F.pad(q.unsqueeze(1) * stencil[:, 1:], (1, 1, 1, 1))  # (B, 4, ny+2, nx+2): mass sent each way
        q = (
            q * stencil[:, 0]
            + moved[:, 0, 1:-1, :-2]  # from the west neighbour, sent east
            + moved[:, 1, 1:-1, 2:]  # from the east neighbour, sent west
            + moved[:, 2, :-2, 1:-1]  # from the south neighbour, sent north
            + moved[:, 3, 2:, 1:-1]  # from the north neighbour, sent south
        )
    return q.reshape(b, ny * nx)


def apply_backward(v: torch.Tensor, stencil: torch.Tensor, n: int = 1) -> torch.Tensor:
    """Column-vector product ``S^n v``: ``(S v)_s = Σ_l a_sl v_l``, the chance that chemicals in ``s`` reach ``v``.

    Args:
        v: Values per block, shape ``(B, m)``.
        stencil: ``(B, 5, ny, nx)`` from :func:`transition_stencil`.
        n: Sub-steps.

    Returns:
        Shape ``(B, m)``.
    """
    b, _, ny, nx = stencil.shape
    w = v.reshape(b, ny, nx)
    for _ in range(n):
        p = F.pad(w, (1, 1, 1, 1))  # neighbours off the grid hold 0
        w = (
            stencil[:, 0] * w
            + stencil[:, 1] * p[:, 1:-1, 2:]  # east neighbour
            + stencil[:, 2] * p[:, 1:-1, :-2]  # west
            + stencil[:, 3] * p[:, 2:, 1:-1]  # north
            + stencil[:, 4] * p[:, :-2, 1:-1]  # south
        )
    return w.reshape(b, ny * nx)


def dense_transition(stencil: torch.Tensor, n: int = 1) -> torch.Tensor:
    """The dense matrix ``A = S^n``, shape ``(B, m, m)`` (the reference the sparse operators are tested against)."""
    b, _, ny, nx = stencil.shape
    m = ny * nx
    eye = torch.eye(m, dtype=stencil.dtype, device=stencil.device).expand(b, m, m)
    # row k of A is e_k A: push each unit vector forward
    rows = apply_forward(eye.reshape(b * m, m), stencil.repeat_interleave(m, dim=0), n)
    return rows.reshape(b, m, m)
