"""The filament plume of the paper (eq. 2-3): a source releasing filaments that are advected by the flow.

Each filament ``i`` moves as

.. math:: \\mathrm{d}\\mathbf X_i = \\mathbf U(\\mathbf X_i, t)\\,\\mathrm dt + \\sigma_n\\,\\mathrm d\\mathbf W_i,

so over a step ``h`` the random displacement is Gaussian with variance ``σ_n² h`` per axis (eq. 3: the position
variance grows linearly with age). Its size (the standard deviation of its Gaussian concentration profile) grows with
age, ``σ_i² = σ_0² + γ · age``, and it carries a fixed amount ``Q`` of chemical, so that the concentration at a point
``x`` is

.. math::
    c(\\mathbf x) = \\sum_i \\frac{Q}{2\\pi\\sigma_i^2}
    \\exp\\left(-\\frac{|\\mathbf x - \\mathbf X_i|^2}{2\\sigma_i^2}\\right).

Storage is fixed: a ring of ``capacity = ceil(rate · max_age)`` slots per plume. The source writes its new filaments
over the oldest slots, so memory does not grow with episode length; filaments that leave the region are switched off
until their slot is reused. All plumes of a batch release in lockstep, so the ring pointer is shared.

Filaments released during a step are spread over it: the ``k``-th of ``n`` new filaments is aged ``h (k+1)/n`` and
placed where the source flow and the noise carry it in that time, so the plume is a continuous stream rather than
clumps spaced ``U h`` apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict

from plume_rl.physics.flow import FarrellFlow, Flow, fast_tensordict, upwind_substep_fused
from plume_rl.physics.grid import Rect, cell_table, interpolate_cells

__all__ = ["FilamentParams", "FilamentPlume", "gaussian_concentration"]


@dataclass(frozen=True)
class FilamentParams:
    """Parameters of the filament plume.

    Attributes:
        release_rate: Filaments released per second (1/s); the paper uses 10 per time unit.
        max_age: Age after which a filament's slot is reused (s).
        initial_size: Standard deviation of a new filament's concentration profile (m).
        growth_rate: Growth ``γ`` of the filament's variance with age (m²/s).
        dispersion: Centre-line-relative dispersion ``σ_n`` of the filament random walk (m/√s).
        amount: Chemical carried by one filament ``Q`` (concentration units · m²).
        region_margin: Filaments farther than this outside the region are switched off (m).
    """

    release_rate: float = 10.0
    max_age: float = 150.0
    initial_size: float = 0.5
    growth_rate: float = 0.02
    dispersion: float = 0.3
    amount: float = 1.0
    region_margin: float = 5.0

    def __post_init__(self) -> None:
        for name in ("release_rate", "max_age", "initial_size", "amount"):
            if getattr(self, name) <= 0:
                raise ValueError(f"FilamentParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("growth_rate", "dispersion", "region_margin"):
            if getattr(self, name) < 0:
                raise ValueError(f"FilamentParams.{name} must be >= 0, got {getattr(self, name)}")

    @property
    def capacity(self) -> int:
        """Filament slots per plume."""
        return math.ceil(self.release_rate * self.max_age)


#: Exponents are clamped at this floor before ``exp``: ``exp(-80) ≈ 2e-35``, so a filament's contribution changes by
#: less than ``2e-35 · Q / (2πσ²)``, while ``exp`` of arguments that underflow takes a slow path on this CPU build
#: (~15x slower; most filament-vehicle pairs are far apart).
EXP_FLOOR = -80.0


def gaussian_concentration(
    points: torch.Tensor,
    pos: torch.Tensor,
    var: torch.Tensor,
    weight: torch.Tensor,
) -> torch.Tensor:
    """Sum of isotropic 2-D Gaussians at query points.

    Args:
        points: Query positions (m), shape ``(B, P, 2)``.
        pos: Filament centres (m), shape ``(B, N, 2)``.
        var: Filament variances (m²), shape ``(B, N)``.
        weight: Filament amounts (0 for switched-off slots), shape ``(B, N)``.

    Returns:
        Concentration, shape ``(B, P)``.
    """
    inv = 0.5 / var
    amp = weight * inv / math.pi  # Q / (2 pi var)
    if torch.compiler.is_compiling() or points.requires_grad or pos.requires_grad or var.requires_grad:
        d2 = (points.unsqueeze(2) - pos.unsqueeze(1)).square().sum(-1)  # (B, P, N)
        e = (-d2 * inv.unsqueeze(1)).clamp(min=EXP_FLOOR)
        return (amp.unsqueeze(1) * torch.exp(e)).sum(-1)
    # Eager: few passes over the (B, P, N) pairs, in place, and the weighted sum as one batched mat-vec product.
    dx = points[..., 0:1] - pos[..., 0].unsqueeze(1)
    dy = points[..., 1:2] - pos[..., 1].unsqueeze(1)
    e = dx.mul_(dx).addcmul_(dy, dy).mul_(inv.neg().unsqueeze(1))
    e = e.clamp_(min=EXP_FLOOR).exp_()
    return torch.bmm(e, amp.to(e.dtype).unsqueeze(-1)).squeeze(-1)


def culled_concentration(
    points: torch.Tensor,
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    params: FilamentParams,
    block: int = 50,
) -> torch.Tensor:
    """The plume concentration of :meth:`FilamentPlume.concentration`, skipping far blocks of filaments.

    The slots are cut into blocks of ``block`` consecutive slots (consecutive releases, so a compact stretch of the
    plume). A block is skipped for a query point when even its nearest possible filament (at the point's distance to
    the bounding box of all the block's slots, with the block's largest variance) has an exponent below
    :data:`EXP_FLOOR`, i.e. every filament of the block contributes less than ``e^-80 ≈ 2e-35`` of its amplitude.
    The remaining (point, block) pairs, typically ~10% in a plume-tracing batch, are evaluated exactly as in
    :func:`gaussian_concentration`. Slots past the last whole block are evaluated densely.

    Args:
        points: Query positions (m), shape ``(B, P, 2)``.
        pos: Filament centres (m), shape ``(B, N, 2)``.
        age: Filament ages (s), shape ``(B, N)``.
        active: Whether each slot holds a filament, shape ``(B, N)``.
        params: Filament parameters (size and amount).
        block: Slots per block.

    Returns:
        Concentration, shape ``(B, P)``.
    """
    b, p, _ = points.shape
    n = pos.shape[1]
    nb = n // block
    m = nb * block
    s0sq, gamma, amount = params.initial_size**2, params.growth_rate, params.amount
    dt = points.dtype
    if nb == 0:
        return gaussian_concentration(points, pos, s0sq + gamma * age, active.to(dt) * amount)
    # Planar blocks (B, nb, 2, block): one copy, then contiguous rows for the reductions and the gathers below.
    xy = pos[:, :m].reshape(b, nb, block, 2).transpose(2, 3).contiguous()
    # Bounding box of each block's slots (switched-off ones included: that only makes the test looser), and the
    # reach beyond which even the block's widest filament (ages grow along the block) is below e^EXP_FLOOR:
    # exp(-d² / (2 var)) >= e^EXP_FLOOR needs d² <= -2 EXP_FLOOR var.
    lo, hi = xy.amin(-1), xy.amax(-1)  # (B, nb, 2)
    reach2 = age[:, :m].reshape(b, nb, block).amax(-1).mul_(-2.0 * EXP_FLOOR * gamma).add_(-2.0 * EXP_FLOOR * s0sq)
    ctr = (lo + hi).mul_(0.5)
    half = (hi - lo).mul_(0.5)
    gx = (points[..., 0:1] - ctr[:, None, :, 0]).abs_().sub_(half[:, None, :, 0]).clamp_min_(0.0)  # (B, P, nb)
    gy = (points[..., 1:2] - ctr[:, None, :, 1]).abs_().sub_(half[:, None, :, 1]).clamp_min_(0.0)
    near = gx.mul_(gx).addcmul_(gy, gy) <= reach2.unsqueeze(1)  # squared distance from the point to the box
    hb, hp, hk = near.nonzero().unbind(1)  # T (plume, point, block) pairs to evaluate
    rows = hb * nb + hk
    pt = hb * p + hp
    fxy = xy.view(b * nb, 2, block).index_select(0, rows)  # (T, 2, block)
    inv = age[:, :m].reshape(b * nb, block).index_select(0, rows).mul_(gamma).add_(s0sq).reciprocal_()  # 1 / var
    on = active[:, :m].reshape(b * nb, block).index_select(0, rows)
    inv = inv.masked_fill_(~on, 0.0)  # switched-off slots contribute nothing
    qq = points.reshape(b * p, 2).index_select(0, pt)  # (T, 2)
    dx = qq[:, 0:1] - fxy[:, 0]
    dy = qq[:, 1:2] - fxy[:, 1]
    e = dx.mul_(dx).addcmul_(dy, dy).mul_(inv).mul_(-0.5).clamp_(min=EXP_FLOOR).exp_()
    part = e.mul_(inv).sum(-1)  # (T,): sum of exp(-d² / (2 var)) / var
    out = torch.zeros(b * p, dtype=dt, device=pos.device).index_add_(0, pt, part, alpha=amount / (2.0 * math.pi))
    out = out.view(b, p)
    if m < n:  # the slots after the last whole block
        out = out + gaussian_concentration(points, pos[:, m:], s0sq + gamma * age[:, m:], active[:, m:].to(dt) * amount)
    return out


def _concentration_kernel(
    points: torch.Tensor,
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    s0sq: float,
    gamma: float,
    q: float,
) -> torch.Tensor:
    """:meth:`FilamentPlume.concentration` as one pure function (compiled into one fused reduction)."""
    weight = active.to(points.dtype) * q
    return gaussian_concentration(points, pos, s0sq + gamma * age, weight)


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


def _advance_grid(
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
    """One filament step on a gridded flow (:class:`FarrellFlow`), velocity by bilinear interpolation of ``uv``.

    Pure tensor function: the random numbers are inputs (drawn by the caller from its generator; see
    :func:`_walk_noise` for their two forms), so that it runs the same eagerly and under ``torch.compile``.
    Returns the moved ``pos``, ``age``, ``active`` and the positions of the new releases ``(B, n_new, 2)``.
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
    """:func:`_advance_grid` written per coordinate (for ``torch.compile``; same arithmetic as the eager path)."""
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


def _advance_vel(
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
    """:func:`_advance_grid` for any flow, with the velocities at the filaments and the sources given."""
    pos, age, active = _move(pos, age, active, vel, _walk_noise(walk, csum, active), dt, sigma * math.sqrt(dt), bounds)
    return (pos, age, active, _release(src, src_vel, fresh, new_age, sigma))


def _release(
    src: torch.Tensor, src_vel: torch.Tensor, z_new: torch.Tensor, new_age: torch.Tensor, sigma: float
) -> torch.Tensor:
    """Positions ``(B, n_new, 2)`` of filaments released ``new_age`` ago at the sources, carried and dispersed."""
    age = new_age.unsqueeze(-1)  # (n_new, 1)
    return src.unsqueeze(1) + src_vel * age + (sigma * age.sqrt()) * z_new


_BLOCK = 50  # slots per block of culled_concentration (50 consecutive releases: 5 s of a 10 /s source)
_CULL_MIN_PAIRS = 200_000  # smallest B * P * N for which culling beats the dense sum (measured, 2 cores)
_COMPILED: dict[object, object] = {}


def _compiled(fn):  # noqa: ANN001, ANN202 - a torch.compile'd version of one of the kernels above
    c = _COMPILED.get(fn)
    if c is None:
        # Vectorise the loops even with the indirect (gathered) loads, and skip the per-element bounds asserts of
        # those loads: every index is clamped into the grid or built from a count, so it is in bounds.
        opts = {"cpp.enable_tiling_heuristics": False, "assert_indirect_indexing": False}
        c = _COMPILED[fn] = torch.compile(fn, dynamic=None, options=opts)
    return c


def _dynamic_batch(*tensors: torch.Tensor | None) -> None:
    """Marks the leading (batch) dimension dynamic, so that sub-batches of partial resets reuse one compiled graph."""
    for t in tensors:
        if t is not None and t.dim() and t.shape[0] > 1:
            torch._dynamo.maybe_mark_dynamic(t, 0)


def _compiled_stencil(
    uv: torch.Tensor, boundary: torch.Tensor, ax: float, ay: float, bx: float, by: float
) -> torch.Tensor:
    """The compiled sub-step of :class:`FarrellFlow` (see :func:`upwind_substep_fused`), for any batch size."""
    _dynamic_batch(uv, boundary)
    return _compiled(upwind_substep_fused)(uv, boundary, ax, ay, bx, by)


class FilamentPlume:
    """A batch of independent filament plumes in a flow.

    The state is a :class:`~tensordict.TensorDict` with batch ``(B,)`` holding ``flow`` (the flow's own state),
    ``pos`` ``(B, N, 2)``, ``age`` ``(B, N)``, ``active`` ``(B, N)``, ``source`` ``(B, 2)`` and ``time`` ``(B,)``.

    Args:
        flow: The flow that carries the filaments.
        params: Filament parameters.
        region: The simulation region; filaments that leave it (plus a margin) are switched off.
        spin_up: How long a new plume runs before it is handed out by :meth:`reset` (s).
        compile: Run the per-filament work of :meth:`step` (and the dense :meth:`concentration`), and the Farrell
            flow's sub-step, as kernels compiled by ``torch.compile`` (one fused loop each), for batches of at
            least two plumes and :attr:`compile_min_slots` slots; single plumes stay eager. The batch size is
            symbolic, so partial resets' sub-batches reuse the compiled graphs. The first call of each kernel
            compiles it (10-30 s on 2 cores; cached on disk by inductor afterwards). Results agree with the eager
            path to float round-off. Also settable later with :meth:`set_compile`.
        fast_noise: Draw the random walk's normals only for the active filaments: switched-off slots need none (their
            positions are never used again), so a plume that has filled its region needs about half the draws, with
            the same statistics for every active filament. With ``False``, a dense ``torch.randn(B, N + n_new, 2)``
            block is drawn per step: the random stream of the original implementation, bit for bit.
    """

    #: Smallest ``B * N`` run by the compiled kernels when ``compile`` is on (single plumes always stay eager, so
    #: that one compiled graph with a symbolic batch size serves every sub-batch of two or more plumes).
    compile_min_slots: int = 4096

    def __init__(
        self,
        flow: Flow,
        params: FilamentParams,
        region: Rect,
        spin_up: float = 120.0,
        *,
        compile: bool = False,
        fast_noise: bool = False,
    ) -> None:
        if spin_up < 0:
            raise ValueError(f"FilamentPlume.spin_up must be >= 0, got {spin_up}")
        self.flow = flow
        self.params = params
        self.region = region
        self.spin_up_time = spin_up
        self.compile = compile
        self.fast_noise = fast_noise
        self._ptr = 0  # next ring slot, shared by all plumes of the batch

    def set_compile(self, enabled: bool = True) -> None:
        """Switches the compiled kernels on or off (see the ``compile`` argument)."""
        self.compile = bool(enabled)

    @property
    def capacity(self) -> int:
        """Filament slots per plume."""
        return self.params.capacity

    def init(self, source: torch.Tensor, *, generator: torch.Generator) -> TensorDict:
        """An empty plume (no filaments yet) at each source.

        Args:
            source: Source positions (m), shape ``(B, 2)``.
            generator: Source of randomness for the flow realisation.
        """
        b, device, n = source.shape[0], source.device, self.capacity
        return TensorDict(
            {
                "flow": self.flow.init(b, generator=generator, device=device),
                "pos": source.unsqueeze(1).expand(b, n, 2).clone(),
                "age": torch.zeros(b, n, device=device),
                "active": torch.zeros(b, n, dtype=torch.bool, device=device),
                "source": source.clone(),
                "time": torch.zeros(b, device=device),
            },
            batch_size=[b],
            device=device,
        )

    def rewind(self) -> None:
        """Puts the shared ring pointer back to slot 0, as after construction (for reproducible restarts)."""
        self._ptr = 0

    def reset(
        self,
        batch: int,
        *,
        dt: float,
        generator: torch.Generator,
        device: torch.device,
        source: torch.Tensor | None = None,
        spin_up: bool = True,
    ) -> TensorDict:
        """New plumes, spun up for :attr:`spin_up_time` so that a plume exists at ``t = 0``.

        Args:
            batch: Number of plumes.
            dt: The step the plumes will be advanced with (s).
            generator: Source of randomness.
            device: Device of the state.
            source: Source positions (m), shape ``(batch, 2)``; required.
            spin_up: If false, return the empty plumes of :meth:`init` (the caller spins them up by stepping).
        """
        if source is None or source.shape != (batch, 2):
            raise ValueError(f"FilamentPlume.reset needs source positions of shape ({batch}, 2)")
        state = self.init(source.to(device), generator=generator)
        if not spin_up:
            return state
        return self.spin_up(state, self.spin_up_time, dt, generator=generator)

    def source(self, state: TensorDict) -> torch.Tensor:
        """Source positions (m), shape ``(B, 2)``."""
        return state["source"]

    def releases_per_step(self, dt: float) -> int:
        """Filaments released in a step of ``dt`` seconds (the rate times ``dt``, rounded)."""
        n = round(self.params.release_rate * dt)
        if n < 1 or not math.isclose(n, self.params.release_rate * dt, rel_tol=1e-6):
            raise ValueError(
                f"release_rate * dt must be a positive whole number of filaments per step, got "
                f"{self.params.release_rate} * {dt} = {self.params.release_rate * dt}"
            )
        if n > self.capacity:
            raise ValueError(f"{n} releases per step exceed the ring capacity {self.capacity}; raise max_age")
        return n

    def step(self, state: TensorDict, dt: float, *, generator: torch.Generator) -> TensorDict:
        """Advances the plumes by ``dt`` seconds: advect and disperse, age, switch off, release.

        Args:
            state: Plume state.
            dt: Time step (s).
            generator: Source of randomness.

        Returns:
            The new state (the input is not modified).
        """
        p = self.params
        n_new = self.releases_per_step(dt)
        fstate = state["flow"]
        pos, age, active, src = state["pos"], state["age"], state["active"], state["source"]
        b, n, _ = pos.shape
        dev = pos.device
        # Random numbers, all from `generator`: the flow's first, then the filaments' random walk and releases.
        if self.compile and isinstance(self.flow, FarrellFlow) and b >= 8:
            flow = self.flow.step_with(fstate, dt, generator=generator, stencil=_compiled_stencil)
        else:
            flow = self.flow.step(fstate, dt, generator=generator)
        if self.fast_noise:
            # One normal pair per active filament, in slot order, and a pair of zeros; then the releases' pairs.
            csum = active.reshape(-1).cumsum(0)
            n_act = int(csum[-1]) if csum.numel() else 0
            walk = torch.empty(n_act + 2, 2, device=dev)  # >= 2 rows, so that its size stays symbolic when compiled
            walk[:n_act].normal_(generator=generator)
            walk[n_act:] = 0.0
            fresh = torch.randn(b, n_new, 2, generator=generator, device=dev)
        else:  # the dense stream: torch.randn for every slot and release (the original implementation's stream)
            dense = torch.randn(b, n + n_new, 2, generator=generator, device=dev)
            walk, csum, fresh = dense[:, :n], None, dense[:, n:].contiguous()
        # spread over the step, oldest first, so the ring always overwrites its oldest slots
        new_age = torch.arange(n_new, 0, -1, device=dev, dtype=pos.dtype) * (dt / n_new)
        m, r = p.region_margin, self.region
        bounds = (r.x_min - m, r.x_max + m, r.y_min - m, r.y_max + m)
        use_compiled = self.compile and b >= 2 and b * n >= self.compile_min_slots
        if isinstance(self.flow, FarrellFlow):
            # Advect with the flow at the start of the step (explicit Euler), disperse with sqrt(dt) scaling.
            args = (pos, age, active, fstate["uv"], src, walk, csum, fresh, new_age)
            kernel = _advance_grid
            consts = (dt, p.dispersion, bounds, self.flow.origin, self.flow.spacing)
        else:
            vel = self.flow.velocity(fstate, pos)
            src_vel = self.flow.velocity(fstate, src.unsqueeze(1))  # (B, 1, 2)
            args = (pos, age, active, vel, src, src_vel, walk, csum, fresh, new_age)
            kernel = _advance_vel
            consts = (dt, p.dispersion, bounds)
        if use_compiled:
            _dynamic_batch(*args[:-1])
            kernel = _compiled(kernel)
        pos, age, active, new_pos = kernel(*args, *consts)
        # Release n_new filaments spread over the step into the oldest ring slots.
        slots = (self._ptr + torch.arange(n_new, device=dev)) % n
        self._ptr = (self._ptr + n_new) % n
        pos.index_copy_(1, slots, new_pos)
        age.index_copy_(1, slots, new_age.expand(b, n_new))
        active[:, slots] = True
        return fast_tensordict(
            {"flow": flow, "pos": pos, "age": age, "active": active, "source": src, "time": state["time"] + dt},
            state.batch_size,
            state.device,
        )

    def spin_up(self, state: TensorDict, duration: float, dt: float, *, generator: torch.Generator) -> TensorDict:
        """Runs fresh plumes for ``duration`` seconds and aligns their rings with the shared pointer.

        The spin-up advances this object's ring pointer by the same number of releases as a normal run would, so it
        first rewinds the pointer, runs, and then checks that the pointer ends where it started. The plume clock is
        reset to zero afterwards, so ``time`` counts from the end of the spin-up.

        Args:
            state: Fresh plumes from :meth:`init`.
            duration: Spin-up time (s), rounded down to whole steps.
            dt: Step (s).
            generator: Source of randomness.
        """
        steps = int(duration / dt + 1e-9)
        if steps == 0:
            return state
        n_new = self.releases_per_step(dt)
        saved = self._ptr
        self._ptr = (saved - steps * n_new) % self.capacity
        for _ in range(steps):
            state = self.step(state, dt, generator=generator)
        assert self._ptr == saved
        state["time"] = torch.zeros_like(state["time"])
        return state

    def variance(self, state: TensorDict) -> torch.Tensor:
        """Variance of each filament's concentration profile (m²), shape ``(B, N)``."""
        return self.params.initial_size**2 + self.params.growth_rate * state["age"]

    def concentration(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Concentration at query points.

        Args:
            state: Plume state.
            points: Positions (m), shape ``(B, P, 2)``.

        Returns:
            Concentration, shape ``(B, P)``.
        """
        p = self.params
        pos, age, active = state["pos"], state["age"], state["active"]
        b, k, n = points.shape[0], points.shape[1], pos.shape[1]
        if k >= 4 and n >= 2 * _BLOCK and b * k * n >= _CULL_MIN_PAIRS:
            # Several points per plume (e.g. K vehicles): skip the blocks of filaments out of reach of each point.
            return culled_concentration(points, pos, age, active, p, block=_BLOCK)
        args = (points, pos, age, active)
        kernel = _concentration_kernel
        if self.compile and b >= 2 and b * k * n >= self.compile_min_slots:
            _dynamic_batch(*args)
            kernel = _compiled(kernel)
        return kernel(*args, p.initial_size**2, p.growth_rate, p.amount)

    def velocity(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Flow velocity (m/s) at query points ``(B, P, 2)``."""
        return self.flow.velocity(state["flow"], points)

    def mean_velocity(self, state: TensorDict) -> torch.Tensor:
        """Mean flow velocity of each realisation (m/s), shape ``(B, 2)``."""
        return self.flow.mean_velocity(state["flow"])
