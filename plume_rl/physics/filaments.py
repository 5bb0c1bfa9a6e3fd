"""The filament plume of the paper (eq. 2-3): a source releasing filaments that are advected by the flow.

Each filament ``i`` moves as

.. math:: \\mathrm{d}\\mathbf X_i = \\mathbf U(\\mathbf X_i, t)\\,\\mathrm dt + \\sigma_n\\,\\mathrm d\\mathbf W_i,

so over a step ``h`` the random displacement is Gaussian with variance ``σ_n² h`` per axis (eq. 3: the position
variance grows linearly with age). Its size (the standard deviation of its Gaussian concentration profile) grows with
age, ``σ_i² = σ_0² + γ · age``, and it carries a fixed amount ``Q`` of chemical, so that the concentration at a point
``x`` is

.. math:: c(\\mathbf x) = \\sum_i \\frac{Q}{2\\pi\\sigma_i^2} \\exp\\left(-\\frac{|\\mathbf x - \\mathbf X_i|^2}{2\\sigma_i^2}\\right).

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

from plume_rl.physics.flow import Flow
from plume_rl.physics.grid import Rect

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
    d2 = (points.unsqueeze(2) - pos.unsqueeze(1)).square().sum(-1)  # (B, P, N)
    inv = 0.5 / var
    amp = weight * inv / math.pi  # Q / (2 pi var)
    return (amp.unsqueeze(1) * torch.exp(-d2 * inv.unsqueeze(1))).sum(-1)


class FilamentPlume:
    """A batch of independent filament plumes in a flow.

    The state is a :class:`~tensordict.TensorDict` with batch ``(B,)`` holding ``flow`` (the flow's own state),
    ``pos`` ``(B, N, 2)``, ``age`` ``(B, N)``, ``active`` ``(B, N)``, ``source`` ``(B, 2)`` and ``time`` ``(B,)``.

    Args:
        flow: The flow that carries the filaments.
        params: Filament parameters.
        region: The simulation region; filaments that leave it (plus a margin) are switched off.
        spin_up: How long a new plume runs before it is handed out by :meth:`reset` (s).
    """

    def __init__(self, flow: Flow, params: FilamentParams, region: Rect, spin_up: float = 120.0) -> None:
        if spin_up < 0:
            raise ValueError(f"FilamentPlume.spin_up must be >= 0, got {spin_up}")
        self.flow = flow
        self.params = params
        self.region = region
        self.spin_up_time = spin_up
        self._ptr = 0  # next ring slot, shared by all plumes of the batch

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
        flow = self.flow.step(state["flow"], dt, generator=generator)
        pos, age, active = state["pos"], state["age"], state["active"]
        b, n, _ = pos.shape
        noise = torch.randn(b, n + n_new, 2, generator=generator, device=pos.device)
        # Advect with the flow at the start of the step (explicit Euler), disperse with sqrt(dt) scaling.
        vel = self.flow.velocity(state["flow"], pos)
        pos = pos + vel * dt + (p.dispersion * math.sqrt(dt)) * noise[:, :n]
        age = age + dt
        active = active & self.region.contains(pos, p.region_margin)
        # Release n_new filaments spread over the step into the oldest ring slots.
        frac = torch.arange(1, n_new + 1, device=pos.device, dtype=pos.dtype) / n_new  # (n_new,)
        new_age = dt * frac
        src = state["source"]
        src_vel = self.flow.velocity(state["flow"], src.unsqueeze(1))  # (B, 1, 2)
        new_pos = (
            src.unsqueeze(1)
            + src_vel * new_age[:, None]
            + p.dispersion * new_age.sqrt()[:, None] * noise[:, n:]
        )
        slots = (self._ptr + torch.arange(n_new, device=pos.device)) % n
        self._ptr = (self._ptr + n_new) % n
        pos = pos.index_copy(1, slots, new_pos)
        age = age.index_copy(1, slots, new_age.expand(b, n_new))
        active = active.index_copy(1, slots, torch.ones(b, n_new, dtype=torch.bool, device=pos.device))
        return TensorDict(
            {"flow": flow, "pos": pos, "age": age, "active": active, "source": src, "time": state["time"] + dt},
            batch_size=state.batch_size,
            device=state.device,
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
        weight = state["active"].to(points.dtype) * self.params.amount
        return gaussian_concentration(points, state["pos"], self.variance(state), weight)

    def velocity(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Flow velocity (m/s) at query points ``(B, P, 2)``."""
        return self.flow.velocity(state["flow"], points)

    def mean_velocity(self, state: TensorDict) -> torch.Tensor:
        """Mean flow velocity of each realisation (m/s), shape ``(B, 2)``."""
        return self.flow.mean_velocity(state["flow"])
