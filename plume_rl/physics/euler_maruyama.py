"""One step of the filaments' stochastic motion (paper eq. 3), by the Euler-Maruyama scheme, and the releases.

Each filament ``i`` moves as

.. math:: \\mathrm{d}\\mathbf X_i = \\mathbf U(\\mathbf X_i, t)\\,\\mathrm dt + \\sigma_n\\,\\mathrm d\\mathbf W_i,

so over a step ``h`` it is advected with the flow at the start of the step (explicit Euler) and displaced by a
Gaussian of variance ``σ_n² h`` per axis (the position variance grows linearly with age). Filaments that leave the
region (plus a margin) are switched off.

Filaments released during a step are spread over it: the ``k``-th of ``n`` new filaments is aged ``h (k+1)/n`` and
placed where the source flow and the noise carry it in that time, so the plume is a continuous stream rather than
clumps spaced ``U h`` apart.

The kernels are pure tensor functions: the random numbers are inputs, drawn by the caller from its generator, so that
they run the same eagerly and under ``torch.compile``.
"""

from __future__ import annotations

import math

import torch

from plume_rl.physics.grid import cell_table, interpolate_cells

__all__ = ["advance_on_grid", "advance_with_velocity"]


def _move(
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    vel: torch.Tensor,
    noise: torch.Tensor,
    dt: float,
    spread: float,
    bounds: tuple[float, float, float, float],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Explicit Euler advection plus the random walk, ageing, and switching off filaments outside ``bounds``."""
    pos = torch.add(pos, vel, alpha=dt).add_(noise, alpha=spread)
    x, y = pos[..., 0], pos[..., 1]
    x_lo, x_hi, y_lo, y_hi = bounds
    inside = (x >= x_lo) & (x <= x_hi) & (y >= y_lo) & (y <= y_hi)
    return pos, age + dt, active & inside


def _walk_noise(src: torch.Tensor, csum: torch.Tensor | None, active: torch.Tensor) -> torch.Tensor:
    """Unit normals of the random walk, ``(B, N, 2)``.

    Dense mode (``csum`` is ``None``): ``src`` are the normals. Sparse mode: ``src`` ``(M + 2, 2)`` holds one normal
    pair per active filament in slot order and then zeros, ``csum`` the running count of active slots
    ``(B * N,)``; switched-off slots get the zeros.
    """
    if csum is None:
        return src
    if torch.compiler.is_compiling():  # fused per slot: gather the pair, mask
        k = (csum - 1).clamp(min=0).view(active.shape)
        return torch.where(active.unsqueeze(-1), src[k], 0.0)
    idx = torch.where(active.reshape(-1), csum - 1, src.shape[0] - 1)
    return src.index_select(0, idx).view(*active.shape, 2)


def advance_on_grid(
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    uv: torch.Tensor,
    src: torch.Tensor,
    walk: torch.Tensor,
    csum: torch.Tensor | None,
    fresh: torch.Tensor,
    new_age: torch.Tensor,
    dt: float,
    sigma: float,
    bounds: tuple[float, float, float, float],
    origin: tuple[float, float],
    spacing: tuple[float, float],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One filament step on a gridded flow (a Farrell flow's ``uv``), velocity by bilinear interpolation of ``uv``.

    Pure tensor function: the random numbers are inputs (drawn by the caller from its generator), so that it runs the
    same eagerly and under ``torch.compile``.

    Args:
        pos: Filament positions (m), shape ``(B, N, 2)``.
        age: Filament ages (s), shape ``(B, N)``.
        active: Whether each slot holds a filament, shape ``(B, N)``.
        uv: Flow velocity on the grid (m/s), shape ``(B, 2, ny, nx)``.
        src: Source positions (m), shape ``(B, 2)``.
        walk: Unit normals of the random walk: ``(B, N, 2)`` if ``csum`` is ``None``, else ``(M + 2, 2)``, one pair
            per active filament in slot order, then zeros.
        csum: ``None``, or the running count of active slots, shape ``(B * N,)`` (switched-off slots get zeros).
        fresh: Unit normals of the releases, shape ``(B, n_new, 2)``.
        new_age: Ages of the releases at the end of the step (s), shape ``(n_new,)``.
        dt: Step (s).
        sigma: Dispersion ``σ_n`` (m/√s).
        bounds: ``(x_lo, x_hi, y_lo, y_hi)`` (m); filaments outside are switched off.
        origin: Grid origin (m).
        spacing: Grid spacing (m).

    Returns:
        The moved ``pos``, the aged ``age``, the updated ``active`` and the positions of the releases
        ``(B, n_new, 2)``.
    """
    if torch.compiler.is_compiling():
        # Planar per-filament formulation: one loop over the filaments with the eight corner values gathered
        # straight from the grid, which inductor vectorises along the filaments.
        return _advance_grid_planar(
            pos, age, active, uv, src, walk, csum, fresh, new_age, dt, sigma, bounds, origin, spacing
        )
    table = cell_table(uv)
    vel = interpolate_cells(table, pos, origin, spacing, uv.shape[-2:])
    src_vel = interpolate_cells(table, src.unsqueeze(1), origin, spacing, uv.shape[-2:])  # (B, 1, 2)
    pos, age, active = _move(pos, age, active, vel, _walk_noise(walk, csum, active), dt, sigma * math.sqrt(dt), bounds)
    return (pos, age, active, _release(src, src_vel, fresh, new_age, sigma))


def _grid_uv(
    uv: torch.Tensor, x: torch.Tensor, y: torch.Tensor, origin: tuple[float, float], spacing: tuple[float, float]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear ``(u, v)`` of a ``(B, 2, ny, nx)`` grid at planar points ``x``, ``y`` ``(B, M)`` (see ``bilinear``)."""
    b, _, ny, nx = uv.shape
    fx = ((x - origin[0]) / spacing[0]).clamp(0.0, nx - 1.0)
    fy = ((y - origin[1]) / spacing[1]).clamp(0.0, ny - 1.0)
    i0 = fx.floor().clamp(max=nx - 2)
    j0 = fy.floor().clamp(max=ny - 2)
    wx, wy = fx - i0, fy - j0
    k = (j0 * nx + i0).long()
    flat = uv.reshape(b, 2 * ny * nx)
    out = []
    for ch in range(2):
        k0 = k + ch * ny * nx
        f00, f01 = flat.gather(1, k0), flat.gather(1, k0 + 1)
        f10, f11 = flat.gather(1, k0 + nx), flat.gather(1, k0 + nx + 1)
        gx = f01 - f00
        out.append(f00 + gx * wx + ((f10 - f00) + ((f11 - f10) - gx) * wx) * wy)
    return out[0], out[1]


def _advance_grid_planar(
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    uv: torch.Tensor,
    src: torch.Tensor,
    walk: torch.Tensor,
    csum: torch.Tensor | None,
    fresh: torch.Tensor,
    new_age: torch.Tensor,
    dt: float,
    sigma: float,
    bounds: tuple[float, float, float, float],
    origin: tuple[float, float],
    spacing: tuple[float, float],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`advance_on_grid` written per coordinate (for ``torch.compile``; same arithmetic as the eager path)."""
    x, y = pos[..., 0], pos[..., 1]
    u, v = _grid_uv(uv, x, y, origin, spacing)
    z = _walk_noise(walk, csum, active)
    zx, zy = z[..., 0], z[..., 1]
    spread = sigma * math.sqrt(dt)
    x = x + u * dt + zx * spread
    y = y + v * dt + zy * spread
    x_lo, x_hi, y_lo, y_hi = bounds
    inside = (x >= x_lo) & (x <= x_hi) & (y >= y_lo) & (y <= y_hi)
    su, sv = _grid_uv(uv, src[:, 0:1], src[:, 1:2], origin, spacing)  # (B, 1)
    src_vel = torch.stack([su, sv], dim=-1)  # (B, 1, 2)
    return torch.stack([x, y], dim=-1), age + dt, active & inside, _release(src, src_vel, fresh, new_age, sigma)


def advance_with_velocity(
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    vel: torch.Tensor,
    src: torch.Tensor,
    src_vel: torch.Tensor,
    walk: torch.Tensor,
    csum: torch.Tensor | None,
    fresh: torch.Tensor,
    new_age: torch.Tensor,
    dt: float,
    sigma: float,
    bounds: tuple[float, float, float, float],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`advance_on_grid` for any flow, with the velocities at the filaments and the sources given.

    Args:
        pos: Filament positions (m), shape ``(B, N, 2)``.
        age: Filament ages (s), shape ``(B, N)``.
        active: Whether each slot holds a filament, shape ``(B, N)``.
        vel: Flow velocity at the filaments (m/s), shape ``(B, N, 2)``.
        src: Source positions (m), shape ``(B, 2)``.
        src_vel: Flow velocity at the sources (m/s), shape ``(B, 1, 2)``.
        walk: Unit normals of the random walk (as for :func:`advance_on_grid`).
        csum: Running count of active slots, or ``None`` (as for :func:`advance_on_grid`).
        fresh: Unit normals of the releases, shape ``(B, n_new, 2)``.
        new_age: Ages of the releases at the end of the step (s), shape ``(n_new,)``.
        dt: Step (s).
        sigma: Dispersion ``σ_n`` (m/√s).
        bounds: ``(x_lo, x_hi, y_lo, y_hi)`` (m); filaments outside are switched off.

    Returns:
        As :func:`advance_on_grid`.
    """
    pos, age, active = _move(pos, age, active, vel, _walk_noise(walk, csum, active), dt, sigma * math.sqrt(dt), bounds)
    return (pos, age, active, _release(src, src_vel, fresh, new_age, sigma))


def _release(
    src: torch.Tensor, src_vel: torch.Tensor, z_new: torch.Tensor, new_age: torch.Tensor, sigma: float
) -> torch.Tensor:
    """Positions ``(B, n_new, 2)`` of filaments released ``new_age`` ago at the sources, carried and dispersed."""
    age = new_age.unsqueeze(-1)  # (n_new, 1)
    return src.unsqueeze(1) + src_vel * age + (sigma * age.sqrt()) * z_new
