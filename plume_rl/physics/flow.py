"""Flow fields: velocity at query points and time, behind one interface.

Every flow keeps its state in a :class:`~tensordict.TensorDict` with one row per independent plume, and is advanced by
a pure ``step(state, dt, generator=...)``. Two simulated flows live here:

* :class:`UniformFlow`: the same velocity everywhere, constant in time (the analytic case).
* :class:`FarrellFlow`: the wind model of Farrell et al. (2002), "Filament-based atmospheric dispersion model to
  achieve short time-scale structure of odor plumes", Environ. Fluid Mech. 2:143-169. A coarse grid velocity field is
  advanced by the advection-diffusion equation

  .. math:: \\partial_t \\mathbf{u} = -(\\mathbf{u}\\cdot\\nabla)\\mathbf{u}
            + \\tfrac12 K_x \\partial_x^2 \\mathbf{u} + \\tfrac12 K_y \\partial_y^2 \\mathbf{u}

  with explicit Euler steps and central differences; the boundary values are the mean flow plus coloured noise at
  the four corners, interpolated linearly along the edges. The field so varies in space and time and the plume
  meanders.

The recorded flow (replayed from a file) lives in :mod:`plume_rl.physics.recorded`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import torch
from tensordict import TensorDict

from plume_rl.physics.grid import Rect, bilinear
from plume_rl.physics.noise import ColouredNoise

__all__ = ["Flow", "UniformFlow", "FarrellFlow", "draw_mean_velocity"]


class Flow(Protocol):
    """What the filament plume and the sensors need from a flow."""

    def init(self, batch: int, *, generator: torch.Generator, device: torch.device) -> TensorDict:
        """Draws ``batch`` independent flow realisations."""
        ...

    def step(self, state: TensorDict, dt: float, *, generator: torch.Generator) -> TensorDict:
        """Advances the flow by ``dt`` seconds."""
        ...

    def velocity(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Velocity (m/s) at ``points`` (m, shape ``(B, P, 2)``), shape ``(B, P, 2)``."""
        ...

    def mean_velocity(self, state: TensorDict) -> torch.Tensor:
        """The realisation's mean flow velocity (m/s), shape ``(B, 2)``."""
        ...


def draw_mean_velocity(
    batch: int,
    speed: float,
    direction_deg: tuple[float, float],
    *,
    generator: torch.Generator,
    device: torch.device,
) -> torch.Tensor:
    """Mean flow velocities with a direction drawn uniformly from a range.

    Args:
        batch: Number of realisations.
        speed: Mean flow speed (m/s).
        direction_deg: Range of the direction, anticlockwise from +x (degrees).
        generator: Source of randomness.
        device: Device of the result.

    Returns:
        Velocities (m/s), shape ``(batch, 2)``.
    """
    lo, hi = direction_deg
    u = torch.rand(batch, generator=generator, device=device)
    theta = torch.deg2rad(lo + (hi - lo) * u)
    return speed * torch.stack([theta.cos(), theta.sin()], dim=-1)


@dataclass(frozen=True)
class UniformFlow:
    """A spatially uniform, steady flow.

    Attributes:
        speed: Flow speed (m/s).
        direction_deg: Range the direction is drawn from per realisation (degrees from +x).
    """

    speed: float = 1.0
    direction_deg: tuple[float, float] = (0.0, 0.0)

    def init(self, batch: int, *, generator: torch.Generator, device: torch.device) -> TensorDict:
        """Draws ``batch`` flow directions."""
        mean = draw_mean_velocity(batch, self.speed, self.direction_deg, generator=generator, device=device)
        return TensorDict({"mean": mean}, batch_size=[batch], device=device)

    def step(self, state: TensorDict, dt: float, *, generator: torch.Generator) -> TensorDict:
        """A steady flow does not change."""
        return state

    def velocity(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """The mean velocity at every point."""
        return state["mean"].unsqueeze(1).expand_as(points)

    def mean_velocity(self, state: TensorDict) -> torch.Tensor:
        """The flow velocity."""
        return state["mean"]


@dataclass(frozen=True)
class FarrellFlow:
    """Farrell et al. (2002) wind model on a coarse grid.

    Attributes:
        region: The rectangle the grid spans (m).
        shape: Grid nodes ``(nx, ny)``.
        speed: Mean flow speed (m/s).
        direction_deg: Range the mean direction is drawn from per realisation (degrees from +x).
        diffusivity: ``(Kx, Ky)`` of the advection-diffusion equation (m²/s).
        noise: Coloured noise added to the mean flow at the four corners (m/s).
        substeps: Explicit Euler sub-steps per call of :meth:`step`.
    """

    region: Rect
    shape: tuple[int, int] = (21, 21)
    speed: float = 1.0
    direction_deg: tuple[float, float] = (0.0, 0.0)
    diffusivity: tuple[float, float] = (2.0, 2.0)
    noise: ColouredNoise = ColouredNoise()
    substeps: int = 1

    def __post_init__(self) -> None:
        nx, ny = self.shape
        if nx < 3 or ny < 3:
            raise ValueError(f"FarrellFlow needs at least 3x3 grid nodes, got shape={self.shape}")
        if self.substeps < 1:
            raise ValueError(f"FarrellFlow.substeps must be >= 1, got {self.substeps}")
        if min(self.diffusivity) <= 0:
            raise ValueError(
                f"FarrellFlow.diffusivity must be > 0 (centred advection without diffusion is unconditionally "
                f"unstable), got {self.diffusivity}"
            )

    @property
    def spacing(self) -> tuple[float, float]:
        """Node spacing ``(dx, dy)`` (m)."""
        nx, ny = self.shape
        return self.region.width / (nx - 1), self.region.height / (ny - 1)

    @property
    def origin(self) -> tuple[float, float]:
        """Position of node ``(0, 0)`` (m)."""
        return self.region.x_min, self.region.y_min

    def stable_time_step(self) -> float:
        """Largest explicit Euler sub-step (s) the scheme tolerates.

        The scheme is forward-time, centred-space (FTCS) for ``∂u/∂t = -(u·∇)u + D_x ∂²u/∂x² + D_y ∂²u/∂y²`` with
        ``D = K/2``. Its von Neumann limits are the diffusion limit ``2h (D_x/dx² + D_y/dy²) <= 1`` and the
        advection limit ``h |u|² / min(D) <= 2`` (centred advection is only stabilised by diffusion), plus the CFL
        condition ``h |u| (1/dx + 1/dy) <= 1``. ``|u|`` is bounded by the mean speed plus four standard deviations of
        the corner noise.

        Returns:
            The sub-step limit (s).
        """
        dx, dy = self.spacing
        d_x, d_y = (0.5 * k for k in self.diffusivity)
        u_max = self.speed + 4.0 * self.noise.stationary_std()
        limits = [1.0 / (2.0 * (d_x / dx**2 + d_y / dy**2))]
        if u_max > 0:
            limits.append(2.0 * min(d_x, d_y) / u_max**2)
            limits.append(1.0 / (u_max * (1.0 / dx + 1.0 / dy)))
        return min(limits)

    def check_time_step(self, dt: float) -> None:
        """Raises ``ValueError`` if ``dt`` split into :attr:`substeps` violates :meth:`stable_time_step`."""
        h = dt / self.substeps
        limit = self.stable_time_step()
        if h > limit:
            need = math.ceil(dt / limit)
            raise ValueError(
                f"FarrellFlow: time step dt={dt} s in {self.substeps} substep(s) gives h={h:.4g} s, above the "
                f"explicit scheme's stability limit {limit:.4g} s (FTCS: h(Kx/dx²+Ky/dy²)<=1, h|u|²<=min(K), "
                f"h|u|(1/dx+1/dy)<=1, with grid spacing {self.spacing} m and |u| <= mean + 4 noise std). Use substeps >= {need} or a smaller dt."
            )

    def init(self, batch: int, *, generator: torch.Generator, device: torch.device) -> TensorDict:
        """Draws ``batch`` mean flows and corner-noise states, and fills the grid with the boundary blend."""
        mean = draw_mean_velocity(batch, self.speed, self.direction_deg, generator=generator, device=device)
        noise = self.noise.init((batch, 2, 4), generator=generator, device=device)
        nx, ny = self.shape
        uv = self._boundary_blend(mean, noise[..., 0], nx, ny)
        return TensorDict({"mean": mean, "noise": noise, "uv": uv}, batch_size=[batch], device=device)

    def step(self, state: TensorDict, dt: float, *, generator: torch.Generator) -> TensorDict:
        """Advances the grid velocity by ``dt`` seconds in :attr:`substeps` explicit Euler steps."""
        self.check_time_step(dt)
        h = dt / self.substeps
        nx, ny = self.shape
        dx, dy = self.spacing
        kx, ky = self.diffusivity
        mean, noise, uv = state["mean"], state["noise"], state["uv"]
        for _ in range(self.substeps):
            noise = self.noise.step(noise, h, generator=generator)
            c = uv[:, :, 1:-1, 1:-1]
            u = c[:, 0:1]
            v = c[:, 1:2]
            ddx = (uv[:, :, 1:-1, 2:] - uv[:, :, 1:-1, :-2]) / (2 * dx)
            ddy = (uv[:, :, 2:, 1:-1] - uv[:, :, :-2, 1:-1]) / (2 * dy)
            d2x = (uv[:, :, 1:-1, 2:] - 2 * c + uv[:, :, 1:-1, :-2]) / dx**2
            d2y = (uv[:, :, 2:, 1:-1] - 2 * c + uv[:, :, :-2, 1:-1]) / dy**2
            interior = c + h * (-u * ddx - v * ddy + 0.5 * kx * d2x + 0.5 * ky * d2y)
            boundary = self._boundary_blend(mean, noise[..., 0], nx, ny)
            uv = boundary.clone()
            uv[:, :, 1:-1, 1:-1] = interior
        return TensorDict({"mean": mean, "noise": noise, "uv": uv}, batch_size=state.batch_size, device=uv.device)

    def velocity(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Bilinear interpolation of the grid velocity at ``points``."""
        return bilinear(state["uv"], points, self.origin, self.spacing)

    def mean_velocity(self, state: TensorDict) -> torch.Tensor:
        """The realisation's mean flow."""
        return state["mean"]

    @staticmethod
    def _boundary_blend(mean: torch.Tensor, corner_noise: torch.Tensor, nx: int, ny: int) -> torch.Tensor:
        """Bilinear blend of the four corner velocities over the grid, shape ``(B, 2, ny, nx)``.

        On the edges this is the linear interpolation between the two corners the edge joins.

        Args:
            mean: Mean flow (m/s), shape ``(B, 2)``.
            corner_noise: Noise at the corners (m/s), shape ``(B, 2, 4)``; corners ordered
                ``(x_min, y_min), (x_max, y_min), (x_min, y_max), (x_max, y_max)``.
            nx: Nodes along x.
            ny: Nodes along y.
        """
        corners = mean.unsqueeze(-1) + corner_noise
        t = torch.linspace(0.0, 1.0, nx, device=mean.device)
        s = torch.linspace(0.0, 1.0, ny, device=mean.device).unsqueeze(-1)
        c00, c10, c01, c11 = (corners[..., k, None, None] for k in range(4))
        return (1 - s) * ((1 - t) * c00 + t * c10) + s * ((1 - t) * c01 + t * c11)
