"""Flow fields: velocity at query points and time, behind one interface.

Every flow keeps its state in a :class:`~tensordict.TensorDict` with one row per independent plume, and is advanced by
a pure ``step(state, dt, generator=...)``. Two simulated flows live here:

* :class:`UniformFlow`: the same velocity everywhere, constant in time (the analytic case).
* :class:`FarrellFlow`: the wind model of Farrell et al. (2002), "Filament-based atmospheric dispersion model to
  achieve short time-scale structure of odor plumes", Environ. Fluid Mech. 2:143-169. A coarse grid velocity field is
  advanced by the advection-diffusion equation

  .. math:: \\partial_t \\mathbf{u} = -(\\mathbf{u}\\cdot\\nabla)\\mathbf{u}
            + \\tfrac12 K_x \\partial_x^2 \\mathbf{u} + \\tfrac12 K_y \\partial_y^2 \\mathbf{u}

  with explicit Euler steps, first-order upwind differences for the advection and central differences for the
  diffusion; the boundary values are the mean flow plus coloured noise at the four corners, interpolated linearly
  along the edges. The field so varies in space and time and the plume meanders. Upwind advection keeps the scheme
  monotone (a discrete maximum principle: the field never exceeds its boundary values) under the time-step limit of
  :meth:`FarrellFlow.stable_time_step`; central advection is not, and blows up once the cell Péclet number
  ``|u| dx / D`` passes 2 (it did on the ``meander`` scenario).

The recorded flow (replayed from a file) lives in :mod:`plume_rl.physics.recorded`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import torch
from tensordict import TensorDict

from plume_rl.physics.grid import Rect, bilinear
from plume_rl.physics.noise import ColouredNoise

__all__ = [
    "Flow",
    "UniformFlow",
    "FarrellFlow",
    "draw_mean_velocity",
    "farrell_substeps",
    "fast_tensordict",
    "upwind_substep",
    "upwind_substep_fused",
]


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


_CHECKED: dict[tuple[object, float], float] = {}  # (flow, dt) -> checked sub-step
_BLEND: dict[tuple[int, int, torch.dtype, torch.device], torch.Tensor] = {}  # corner-blend weights


def fast_tensordict(source: dict, batch_size: torch.Size, device: torch.device | None) -> TensorDict:
    """A :class:`TensorDict` from entries already known to be consistent (skips the ~0.1 ms of checks per call)."""
    try:
        return TensorDict._new_unsafe(source, batch_size=batch_size, device=device)
    except (AttributeError, TypeError):  # private API of tensordict 0.14; fall back to the checked constructor
        return TensorDict(source, batch_size=batch_size, device=device)


def _shift(grid: torch.Tensor, dj: int, di: int, channel: int | None = None) -> torch.Tensor:
    """The interior ``[1:-1, 1:-1]`` of a ``(B, C, ny, nx)`` grid shifted by ``(dj, di)`` nodes, as one strided view.

    With ``channel``, only that channel (kept as a size-1 dimension). One ``as_strided`` call instead of the four
    slicing ops of ``grid[:, :, 1 + dj : ny - 1 + dj, 1 + di : nx - 1 + di]``.
    """
    b, c, ny, nx = grid.shape
    if torch.compiler.is_compiling():  # slicing is free when traced, and as_strided does not trace
        ch = slice(None) if channel is None else slice(channel, channel + 1)
        return grid[:, ch, 1 + dj : ny - 1 + dj, 1 + di : nx - 1 + di]
    sb, sc, sy, sx = grid.stride()
    offset = grid.storage_offset() + (1 + dj) * sy + (1 + di) * sx
    if channel is not None:
        offset += channel * sc
        c = 1
    return grid.as_strided((b, c, ny - 2, nx - 2), (sb, sc, sy, sx), offset)


def farrell_substeps(
    mean: torch.Tensor,
    noise: torch.Tensor,
    uv: torch.Tensor,
    xi: torch.Tensor,
    blend: torch.Tensor,
    *,
    corner_noise: ColouredNoise,
    ax: float,
    ay: float,
    bx: float,
    by: float,
    h: float,
    stencil: Callable[..., torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The pure core of :meth:`FarrellFlow.step`: ``xi.shape[0]`` sub-steps of corner noise and the upwind scheme.

    Args:
        mean: Mean flows (m/s), shape ``(B, 2)``.
        noise: Corner-noise states ``(x, ẋ)``, shape ``(B, 2, 4, 2)``.
        uv: Grid velocity, shape ``(B, 2, ny, nx)``.
        xi: Unit normals driving the noise, shape ``(S, B, 2, 4)``.
        blend: Corner-blend weights, shape ``(4, ny * nx)``.
        ax: Coefficient ``h Kx / (2 dx²)`` (see :meth:`FarrellFlow.coefficients`).
        ay: Coefficient ``h Ky / (2 dy²)``.
        bx: Coefficient ``h / (2 dx)``.
        by: Coefficient ``h / (2 dy)``.
        corner_noise: The corner noise's model; its :meth:`ColouredNoise.advance` is the update.
        h: Sub-step (s).
        stencil: The sub-step ``stencil(uv, boundary, ax, ay, bx, by) -> uv``; default :func:`upwind_substep`
            (eager, in place into ``boundary``); :func:`upwind_substep_fused` is the one to ``torch.compile``.

    Returns:
        The new ``noise`` and ``uv``.
    """
    b, c, ny, nx = uv.shape
    steps = xi.shape[0]
    # The corner noise does not depend on the grid: run its sub-steps first and blend all boundaries at once.
    xs = []
    for k in range(steps):
        noise = corner_noise.advance(noise, h, xi[k])
        xs.append(noise[..., 0])
    corners = torch.stack(xs).add_(mean.unsqueeze(-1))  # (S, B, 2, 4)
    bnd = torch.matmul(corners, blend).view(steps, b, c, ny, nx)  # every sub-step's boundary blend over the grid
    if stencil is None:
        for k in range(steps):
            uv = upwind_substep(uv, bnd[k], ax, ay, bx, by)
        return noise, uv.clone()  # not a view into the stacked boundaries (keeps the state small)
    for k in range(steps):
        uv = stencil(uv, bnd[k].contiguous() if k else bnd[k], ax, ay, bx, by)
    return noise, uv


def upwind_substep(
    uv: torch.Tensor, boundary: torch.Tensor, ax: float, ay: float, bx: float, by: float
) -> torch.Tensor:
    """One explicit sub-step of the grid velocity, written into the interior of ``boundary`` (returned).

    ``c' = c + (ax + bx |u|) (E + W - 2c) + (ay + by |v|) (N + S - 2c) - bx u (E - W) - by v (N - S)`` on the
    interior nodes: central diffusion and first-order upwind advection, written as central advection plus the
    upwind scheme's own diffusion ``|u| dx / 2``. The boundary nodes are taken from ``boundary`` (the corner blend).
    Eager formulation: strided views and in-place ops.
    """
    uv = uv.contiguous()
    ctr, east, west = _shift(uv, 0, 0), _shift(uv, 0, 1), _shift(uv, 0, -1)
    north, south = _shift(uv, 1, 0), _shift(uv, -1, 0)
    u, v = _shift(uv, 0, 0, channel=0), _shift(uv, 0, 0, channel=1)
    lap_x = torch.sub(east + west, ctr, alpha=2.0)
    lap_y = torch.sub(north + south, ctr, alpha=2.0)
    inner = torch.add(ctr, lap_x, alpha=ax).add_(lap_y, alpha=ay)
    inner = inner.addcmul_(u.abs(), lap_x, value=bx).addcmul_(v.abs(), lap_y, value=by)
    inner = inner.addcmul_(u, east - west, value=-bx).addcmul_(v, north - south, value=-by)
    _shift(boundary, 0, 0).copy_(inner)
    return boundary


def upwind_substep_fused(
    uv: torch.Tensor, boundary: torch.Tensor, ax: float, ay: float, bx: float, by: float
) -> torch.Tensor:
    """:func:`upwind_substep` as a pure function for ``torch.compile`` (one fused loop, a new tensor, same maths)."""
    ctr = uv[:, :, 1:-1, 1:-1]
    east, west = uv[:, :, 1:-1, 2:], uv[:, :, 1:-1, :-2]
    north, south = uv[:, :, 2:, 1:-1], uv[:, :, :-2, 1:-1]
    u, v = uv[:, 0:1, 1:-1, 1:-1], uv[:, 1:2, 1:-1, 1:-1]
    lap_x, lap_y = (east + west) - 2.0 * ctr, (north + south) - 2.0 * ctr
    inner = ctr + (ax + bx * u.abs()) * lap_x + (ay + by * v.abs()) * lap_y
    inner = inner - bx * u * (east - west) - by * v * (north - south)
    mid = torch.cat([boundary[:, :, 1:-1, :1], inner, boundary[:, :, 1:-1, -1:]], dim=3)
    return torch.cat([boundary[:, :, :1], mid, boundary[:, :, -1:]], dim=2)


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

        The scheme (:func:`upwind_substep`) is forward Euler for ``∂u/∂t = -(u·∇)u + D_x ∂²u/∂x² + D_y ∂²u/∂y²``
        with ``D = K/2``, central diffusion and first-order upwind advection. It is monotone, every new value a convex
        combination of old ones (so bounded by the boundary values, and stable), when the centre weight stays
        non-negative: ``h (|u|/dx + |v|/dy + 2 D_x/dx² + 2 D_y/dy²) <= 1``. ``|u|`` and ``|v|`` are bounded by the
        mean speed plus four standard deviations of the corner noise.

        Returns:
            The sub-step limit (s).
        """
        dx, dy = self.spacing
        d_x, d_y = (0.5 * k for k in self.diffusivity)
        u_max = self.speed + 4.0 * self.noise.stationary_std()
        return 1.0 / (u_max / dx + u_max / dy + 2.0 * d_x / dx**2 + 2.0 * d_y / dy**2)

    def check_time_step(self, dt: float) -> None:
        """Raises ``ValueError`` if ``dt`` split into :attr:`substeps` violates :meth:`stable_time_step`."""
        h = dt / self.substeps
        limit = self.stable_time_step()
        if h > limit:
            need = math.ceil(dt / limit)
            raise ValueError(
                f"FarrellFlow: time step dt={dt} s in {self.substeps} substep(s) gives h={h:.4g} s, above the "
                f"explicit scheme's stability limit {limit:.4g} s (monotone upwind scheme: "
                f"h(|u|/dx+|u|/dy+Kx/dx²+Ky/dy²)<=1, with grid spacing {self.spacing} m and |u| <= mean + 4 noise "
                f"std). Use substeps >= {need} or a smaller dt."
            )

    def init(self, batch: int, *, generator: torch.Generator, device: torch.device) -> TensorDict:
        """Draws ``batch`` mean flows and corner-noise states, and fills the grid with the boundary blend."""
        mean = draw_mean_velocity(batch, self.speed, self.direction_deg, generator=generator, device=device)
        noise = self.noise.init((batch, 2, 4), generator=generator, device=device)
        nx, ny = self.shape
        corners = mean.unsqueeze(-1) + noise[..., 0]  # (B, 2, 4)
        uv = torch.matmul(corners, self._blend_weights(corners)).view(batch, 2, ny, nx)
        return TensorDict({"mean": mean, "noise": noise, "uv": uv}, batch_size=[batch], device=device)

    def step(self, state: TensorDict, dt: float, *, generator: torch.Generator) -> TensorDict:
        """Advances the grid velocity by ``dt`` seconds in :attr:`substeps` explicit Euler steps."""
        return self.step_with(state, dt, generator=generator)

    def step_with(
        self,
        state: TensorDict,
        dt: float,
        *,
        generator: torch.Generator,
        stencil: Callable[..., torch.Tensor] | None = None,
    ) -> TensorDict:
        """:meth:`step` with a replaceable sub-step (e.g. :func:`upwind_substep_fused` under ``torch.compile``).

        The corner noise is drawn here, one ``(B, 2, 4)`` block per sub-step from ``generator`` (the same stream
        :meth:`ColouredNoise.step` would draw), and handed to :func:`farrell_substeps`.
        """
        h = self.substep(dt)
        mean, noise, uv = state["mean"], state["noise"], state["uv"]
        xi = torch.empty((self.substeps, *noise.shape[:-1]), dtype=noise.dtype, device=noise.device)
        for k in range(self.substeps):
            xi[k].normal_(generator=generator)
        noise, uv = farrell_substeps(
            mean,
            noise,
            uv,
            xi,
            self._blend_weights(uv),
            corner_noise=self.noise,
            stencil=stencil,
            **self.coefficients(h),
        )
        return fast_tensordict({"mean": mean, "noise": noise, "uv": uv}, state.batch_size, uv.device)

    def substep(self, dt: float) -> float:
        """The sub-step ``dt / substeps`` (s), after checking it against the stability limit (cached per ``dt``)."""
        ok = _CHECKED.get((self, dt))
        if ok is None:
            self.check_time_step(dt)  # raises if unstable
            _CHECKED[(self, dt)] = ok = dt / self.substeps
        return ok

    def coefficients(self, h: float) -> dict[str, float]:
        """Scalar coefficients of one sub-step of ``h`` seconds.

        The interior update is :func:`upwind_substep`'s, with ``ax = h Kx / (2 dx²)``, ``ay = h Ky / (2 dy²)``,
        ``bx = h / (2 dx)``, ``by = h / (2 dy)``, regrouped so that a uniform field is reproduced exactly.
        """
        dx, dy = self.spacing
        kx, ky = self.diffusivity
        return {"ax": 0.5 * kx * h / dx**2, "ay": 0.5 * ky * h / dy**2, "bx": h / (2 * dx), "by": h / (2 * dy), "h": h}

    def _blend_weights(self, like: torch.Tensor) -> torch.Tensor:
        """Bilinear blend weights of the four corners over the grid, shape ``(4, ny * nx)``, cached per dtype/device.

        Corners are ordered ``(x_min, y_min), (x_max, y_min), (x_min, y_max), (x_max, y_max)``; on the edges the
        blend is the linear interpolation between the two corners the edge joins.
        """
        nx, ny = self.shape
        key = (nx, ny, like.dtype, like.device)
        wts = _BLEND.get(key)
        if wts is None:
            t = torch.linspace(0.0, 1.0, nx, dtype=like.dtype, device=like.device)
            s = torch.linspace(0.0, 1.0, ny, dtype=like.dtype, device=like.device).unsqueeze(-1)
            wts = torch.stack([(1 - s) * (1 - t), (1 - s) * t, s * (1 - t), s * t]).reshape(4, ny * nx)
            _BLEND[key] = wts
        return wts

    def velocity(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Bilinear interpolation of the grid velocity at ``points``."""
        return bilinear(state["uv"], points, self.origin, self.spacing)

    def mean_velocity(self, state: TensorDict) -> torch.Tensor:
        """The realisation's mean flow."""
        return state["mean"]
