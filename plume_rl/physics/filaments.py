"""The filament plume of the paper (eq. 2-3): a source releasing filaments into a flow, held in a ring of slots.

The filaments' motion is in :mod:`plume_rl.physics.euler_maruyama` and their concentration field in
:mod:`plume_rl.physics.gaussian_sum`; this module holds their storage and the plume state.

Storage is fixed: a ring of ``capacity = ceil(rate · max_age)`` slots per plume. The source writes its new filaments
over the oldest slots, so memory does not grow with episode length; filaments that leave the region are switched off
until their slot is reused. Each plume's next slot (its ring pointer) is part of its state, so :class:`FilamentPlume`
itself holds nothing that changes during a run. Plumes made together start at slot 0 and release in lockstep;
plumes made to join running ones (``alongside``) start at their slot, so that all rows of a batch write the same
slots and a row's filaments sit in the same slots whichever batch it was simulated in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict

from plume_rl.config import check
from plume_rl.physics import fused as fused_kernels
from plume_rl.physics.euler_maruyama import advance_on_grid, advance_with_velocity
from plume_rl.physics.flow import FarrellFlow, Flow, fast_tensordict, upwind_substep_fused
from plume_rl.physics.gaussian_sum import culled_concentration, filament_concentration
from plume_rl.physics.grid import Rect

__all__ = ["FilamentParams", "FilamentPlume"]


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
            check(name, getattr(self, name), gt=0)
        for name in ("growth_rate", "dispersion", "region_margin"):
            check(name, getattr(self, name), ge=0)

    @property
    def capacity(self) -> int:
        """Filament slots per plume."""
        return math.ceil(self.release_rate * self.max_age)


_BLOCK = 50  # slots per block of culled_concentration (50 consecutive releases: 5 s of a 10 /s source)
_CULL_MIN_PAIRS = 200_000  # smallest B * P * N for which culling beats the dense sum (measured, 2 cores)
_COMPILED: dict[object, object] = {}


def _compiled(fn):  # noqa: ANN001, ANN202 - a torch.compile'd version of a kernel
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
    ``pos`` ``(B, N, 2)``, ``age`` ``(B, N)``, ``active`` ``(B, N)``, ``source`` ``(B, 2)``, ``time`` ``(B,)`` and
    ``slot`` ``(B,)`` (int64: the ring slot each plume writes its next release to). The object itself holds only
    configuration: every method is a function of the state it is given, so any number of states can be run with one
    model.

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
        fused: Run the step (on a :class:`~plume_rl.physics.flow.FarrellFlow`) and the concentration as the fused
            loops of :mod:`plume_rl.physics.fused` (Numba, CPU): one pass over the live filaments, so switched-off
            slots cost nothing. Their random walk comes from a counter-based generator keyed from ``generator``
            (same statistics, another stream than ``torch.randn``'s). Needs Numba (``pip install
            "plume-rl[fast]"``); other flows and devices keep the torch kernels.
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
        fused: bool = False,
    ) -> None:
        if spin_up < 0:
            raise ValueError(f"FilamentPlume.spin_up must be >= 0, got {spin_up}")
        self.flow = flow
        self.params = params
        self.region = region
        self.spin_up_time = spin_up
        self.compile = compile
        self.fast_noise = fast_noise
        if fused and not fused_kernels.AVAILABLE:
            raise ValueError('FilamentPlume(fused=True) needs Numba: pip install "plume-rl[fast]"')
        self.fused = fused

    def set_compile(self, enabled: bool = True) -> None:
        """Switches the compiled kernels on or off (see the ``compile`` argument)."""
        self.compile = bool(enabled)

    @property
    def capacity(self) -> int:
        """Filament slots per plume."""
        return self.params.capacity

    def init(
        self, source: torch.Tensor, *, generator: torch.Generator, alongside: TensorDict | None = None
    ) -> TensorDict:
        """An empty plume (no filaments yet) at each source.

        Args:
            source: Source positions (m), shape ``(B, 2)``.
            generator: Source of randomness for the flow realisation.
            alongside: Running plumes the new ones will be batched with; the new rings start at the slot of its first
                row (else at slot 0).
        """
        b, device, n = source.shape[0], source.device, self.capacity
        if alongside is None:
            slot = torch.zeros(b, dtype=torch.long, device=device)
        else:
            slot = alongside["slot"][:1].to(device).expand(b).clone()
        return TensorDict(
            {
                "flow": self.flow.init(b, generator=generator, device=device),
                "pos": source.unsqueeze(1).expand(b, n, 2).clone(),
                "age": torch.zeros(b, n, device=device),
                "active": torch.zeros(b, n, dtype=torch.bool, device=device),
                "source": source.clone(),
                "time": torch.zeros(b, device=device),
                "slot": slot,
            },
            batch_size=[b],
            device=device,
        )

    def reset(
        self,
        batch: int,
        *,
        dt: float,
        generator: torch.Generator,
        device: torch.device,
        source: torch.Tensor | None = None,
        spin_up: bool = True,
        alongside: TensorDict | None = None,
    ) -> TensorDict:
        """New plumes, spun up for :attr:`spin_up_time` so that a plume exists at ``t = 0``.

        Args:
            batch: Number of plumes.
            dt: The step the plumes will be advanced with (s).
            generator: Source of randomness.
            device: Device of the state.
            source: Source positions (m), shape ``(batch, 2)``; required.
            spin_up: If false, return the empty plumes of :meth:`init` (the caller spins them up by stepping).
            alongside: Running plumes the new ones will be batched with (rows copied into or concatenated to it):
                the new plumes end their spin-up at its ring slot, so that every row writes the same slots (see
                :meth:`spin_up`). Without it they end at slot 0, as plumes made together at the start of a run.
        """
        if source is None or source.shape != (batch, 2):
            raise ValueError(f"FilamentPlume.reset needs source positions of shape ({batch}, 2)")
        state = self.init(source.to(device), generator=generator, alongside=alongside)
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
        pos, age, active, src, slot = state["pos"], state["age"], state["active"], state["source"], state["slot"]
        b, n, _ = pos.shape
        dev = pos.device
        # Random numbers, all from `generator`: the flow's first, then the filaments' random walk and releases.
        if self._fused_on(pos):
            flow = self.flow.step_with(fstate, dt, generator=generator, stencil=fused_kernels.upwind_substep_fused)
        elif self.compile and isinstance(self.flow, FarrellFlow) and b >= 8:
            flow = self.flow.step_with(fstate, dt, generator=generator, stencil=_compiled_stencil)
        else:
            flow = self.flow.step(fstate, dt, generator=generator)
        if self._fused_on(pos):
            return self._step_fused(state, flow, dt, n_new, generator)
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
            kernel = advance_on_grid
            consts = (dt, p.dispersion, bounds, self.flow.origin, self.flow.spacing)
        else:
            vel = self.flow.velocity(fstate, pos)
            src_vel = self.flow.velocity(fstate, src.unsqueeze(1))  # (B, 1, 2)
            args = (pos, age, active, vel, src, src_vel, walk, csum, fresh, new_age)
            kernel = advance_with_velocity
            consts = (dt, p.dispersion, bounds)
        if use_compiled:
            _dynamic_batch(*args[:-1])
            kernel = _compiled(kernel)
        pos, age, active, new_pos = kernel(*args, *consts)
        # Release n_new filaments spread over the step into each ring's oldest slots, from its own pointer.
        slots = (slot.unsqueeze(1) + torch.arange(n_new, device=dev)).remainder_(n)  # (B, n_new)
        pos.scatter_(1, slots.unsqueeze(-1).expand(b, n_new, 2), new_pos)
        age.scatter_(1, slots, new_age.expand(b, n_new))
        active.scatter_(1, slots, True)
        return fast_tensordict(
            {
                "flow": flow,
                "pos": pos,
                "age": age,
                "active": active,
                "source": src,
                "time": state["time"] + dt,
                "slot": (slot + n_new).remainder_(n),
            },
            state.batch_size,
            state.device,
        )

    def _fused_on(self, pos: torch.Tensor) -> bool:
        return self.fused and pos.device.type == "cpu" and isinstance(self.flow, FarrellFlow)

    def _step_fused(
        self, state: TensorDict, flow: TensorDict, dt: float, n_new: int, generator: torch.Generator
    ) -> TensorDict:
        """The filament part of :meth:`step`, by :func:`~plume_rl.physics.fused.advance_on_grid_fused`."""
        p, r, slot = self.params, self.region, state["slot"]
        m = p.region_margin
        key = int(torch.randint(-(2**63), 2**63 - 1, (), generator=generator, device=generator.device))
        pos, age, active = fused_kernels.advance_on_grid_fused(
            state["pos"],
            state["age"],
            state["active"],
            state["flow"]["uv"],
            state["source"],
            slot,
            key,
            dt=dt,
            sigma=p.dispersion,
            bounds=(r.x_min - m, r.x_max + m, r.y_min - m, r.y_max + m),
            origin=self.flow.origin,
            spacing=self.flow.spacing,
            n_new=n_new,
        )
        return fast_tensordict(
            {
                "flow": flow,
                "pos": pos,
                "age": age,
                "active": active,
                "source": state["source"],
                "time": state["time"] + dt,
                "slot": (slot + n_new).remainder_(self.capacity),
            },
            state.batch_size,
            state.device,
        )

    def spin_up(self, state: TensorDict, duration: float, dt: float, *, generator: torch.Generator) -> TensorDict:
        """Runs fresh plumes for ``duration`` seconds, ending at the ring slot they were made with.

        The spin-up advances the plumes' ring pointers by as many releases as a normal run would, so it first moves
        them back by that many slots, runs, and then checks that they end where they started: plumes made
        ``alongside`` running ones (:meth:`reset`) thus write the same slots as those. The plume clock is reset to
        zero afterwards, so ``time`` counts from the end of the spin-up.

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
        end = state["slot"]
        state = state.clone(recurse=False)
        state["slot"] = (end - steps * n_new).remainder(self.capacity)
        for _ in range(steps):
            state = self.step(state, dt, generator=generator)
        assert torch.equal(state["slot"], end)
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
        culled = k >= 4 and n >= 2 * _BLOCK and b * k * n >= _CULL_MIN_PAIRS
        if self._fused_on(pos) and not culled:
            return fused_kernels.filament_concentration_fused(
                points, pos, age, active, p.initial_size**2, p.growth_rate, p.amount
            ).to(points.dtype)
        if culled:
            # Several points per plume (e.g. K vehicles): skip the blocks of filaments out of reach of each point.
            return culled_concentration(
                points,
                pos,
                age,
                active,
                initial_size=p.initial_size,
                growth_rate=p.growth_rate,
                amount=p.amount,
                block=_BLOCK,
            )
        args = (points, pos, age, active)
        kernel = filament_concentration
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
