"""The paper's "dynamic programming" expert: the hidden-Markov source-likelihood map of Algorithm 1.

Hu, Song & Chen (2019), Section IV. The region is divided into ``m`` blocks
(:class:`~plume_rl.policies.blocks.BlockGrid`); ``A(t)`` is the chemical transition matrix between blocks derived
from the (estimated) flow. With ``π`` the probability that each block holds the source, the recursions are

* eq. 8, the plume likelihood map: ``α(t_n) = [π + n α(t_{n-1}) A(t_{n-1})] / (n + 1)``;
* eq. 7, 14: ``Φ(t_n, t_i) = A(t_i) ⋯ A(t_{n-1})`` and ``Ψ(t_n) = [I + n Ψ(t_{n-1}) A(t_{n-1})] / (n + 1)
  = Σ_{i=0..n} Φ(t_n, t_i) / (n + 1)``;
* eq. 13: ``β_k(t_n) = Ψ(t_n) e_k``, which source blocks would put chemicals in the vehicle's block ``k`` now;
* eq. 15: on a detection ``π ← (1 - ε_d) π + ε_d β̂``, otherwise ``π ← (1 + ε_nd) π - ε_nd β̂``, with
  ``β̂ = β / ‖β‖₂``;
* step 10: the vehicle heads for the centre of ``argmax_s α_s``.

**Sparsity.** ``A`` is local (a block reaches only its four neighbours per sub-step, :mod:`~plume_rl.policies.blocks`)
but ``Ψ`` is dense, and updating it costs ``O(m²)`` per step (``O(m³)`` as a dense matrix product). Only one column
of ``Ψ`` is ever used, so :class:`HMMSourceMap` computes ``β_k = Σ_i Φ(t_n, t_i) e_k / (n + 1)`` directly by the
backward recursion of eq. 12, ``v ← A(t_i) v`` from ``v = e_k``, over the last ``horizon`` steps: ``O(horizon · m)``
per step, linear in ``m``. Releases older than ``horizon`` steps are dropped; with ``horizon`` at least the time the
flow needs to carry chemicals across the region, their contribution has left the region (``A`` is sub-stochastic),
and with ``horizon ≥ n`` the map equals the dense one exactly (:class:`DenseHMMSourceMap`, tested).

**Flow.** As in the paper, the flow is known only through the vehicle's own measurements, interpolated over the
blocks (:class:`MeasuredFlowMap`: Gaussian-kernel regression with forgetting, falling back on the running mean flow
far from where the vehicle has been). ``oracle_flow=True`` reads the true field at the block centres instead.

Two choices the paper leaves open are made explicit here: ``π`` is clamped at zero and renormalised to sum 1 after
each update (eq. 15 can make it negative), and ties of ``argmax α`` (e.g. a uniform prior) go to the nearest block.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from plume_rl.policies.base import PlumePolicy, heading_towards
from plume_rl.policies.blocks import BlockGrid, apply_backward, apply_forward, dense_transition, transition_stencil

__all__ = [
    "PAPER_CONFIG",
    "DPExpert",
    "DenseHMMSourceMap",
    "HMMSourceMap",
    "MeasuredFlowMap",
    "update_source_probability",
]


def update_source_probability(
    pi: torch.Tensor,
    beta: torch.Tensor,
    detected: torch.Tensor,
    epsilon_d: float,
    epsilon_nd: float,
    prior: torch.Tensor,
    mode: Literal["paper", "bayes"] = "paper",
) -> torch.Tensor:
    """Eq. 15: moves ``π`` towards (detection) or away from (no detection) the blocks in ``β``.

    ``paper`` is eq. 15 as printed, additive in ``β̂ = β / ‖β‖₂``: ``π ← (1 - ε_d) π + ε_d β̂`` on a detection,
    ``π ← (1 + ε_nd) π - ε_nd β̂`` otherwise. ``bayes`` reads ``β̃ = β / max β`` as the likelihood of a detection
    given the source block and updates multiplicatively: ``π ← π ((1 - ε_d) + ε_d β̃)`` on a detection,
    ``π ← π (1 - ε_nd β̃)`` otherwise, so that detections from different places intersect instead of adding up.
    The result is clamped at 0 and renormalised to sum 1; a row that would vanish falls back on ``prior``.

    Args:
        pi: Source probability per block, shape ``(B, m)``.
        beta: ``β_k(t_n)``, shape ``(B, m)``.
        detected: Detection at the vehicle, shape ``(B,)`` bool.
        epsilon_d: ``ε_d`` in ``(0, 1)``.
        epsilon_nd: ``ε_nd`` in ``(0, 1)``.
        prior: Fallback distribution, shape ``(B, m)``.
        mode: ``paper`` or ``bayes``.

    Returns:
        The updated ``π``, shape ``(B, m)``.
    """
    d = detected.unsqueeze(-1)
    if mode == "paper":
        b_hat = beta / beta.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        new = torch.where(d, (1 - epsilon_d) * pi + epsilon_d * b_hat, (1 + epsilon_nd) * pi - epsilon_nd * b_hat)
    elif mode == "bayes":
        b_til = beta / beta.amax(dim=-1, keepdim=True).clamp_min(1e-30)
        new = pi * torch.where(d, (1 - epsilon_d) + epsilon_d * b_til, 1 - epsilon_nd * b_til)
    else:
        raise ValueError(f"mode must be 'paper' or 'bayes', got {mode!r}")
    new = new.clamp_min(0.0)
    total = new.sum(-1, keepdim=True)
    return torch.where(total > 1e-30, new / total.clamp_min(1e-30), prior)


def _discount_block(pi: torch.Tensor, block: torch.Tensor, searched: torch.Tensor) -> torch.Tensor:
    """Scales ``π`` of each row's block ``block`` by ``1 - searched`` (no renormalisation: eq. 15 follows)."""
    scale = torch.ones_like(pi).scatter_(1, block.unsqueeze(-1), (1.0 - searched).clamp(0.0, 1.0).unsqueeze(-1))
    return pi * scale


class HMMSourceMap:
    """The maps of Algorithm 1 for ``B`` vehicles, with the sparse ``O(horizon · m)`` update.

    Args:
        batch: Number of vehicles ``B``.
        grid: The block grid.
        horizon: Steps of ``A(t)`` history kept for ``β`` (see the module docstring).
        epsilon_d: ``ε_d`` of eq. 15.
        epsilon_nd: ``ε_nd`` of eq. 15.
        update: ``paper`` (eq. 15) or ``bayes``, see :func:`update_source_probability`.
        device: Torch device.

    Attributes:
        pi: ``π``, source probability per block, ``(B, m)``.
        alpha: ``α(t_n, t_0)``, probability that each block holds detectable chemicals, ``(B, m)``.
        beta: ``β_k(t_n, t_0)`` of the last update, ``(B, m)``.
        count: ``n``, updates since each row's episode started, ``(B,)``.
    """

    def __init__(
        self,
        batch: int,
        grid: BlockGrid,
        *,
        horizon: int = 150,
        epsilon_d: float = 0.5,
        epsilon_nd: float = 0.05,
        update: Literal["paper", "bayes"] = "paper",
        device: torch.device | str = "cpu",
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        for name, eps in (("epsilon_d", epsilon_d), ("epsilon_nd", epsilon_nd)):
            if not 0 < eps < 1:
                raise ValueError(f"{name} must be in (0, 1), got {eps}")
        self.grid, self.horizon = grid, horizon
        if update not in ("paper", "bayes"):
            raise ValueError(f"update must be 'paper' or 'bayes', got {update!r}")
        self.epsilon_d, self.epsilon_nd, self.update_mode = epsilon_d, epsilon_nd, update
        m = grid.m
        self.prior = torch.full((batch, m), 1.0 / m, device=device)
        self.pi = self.prior.clone()
        self.alpha = self.prior.clone()
        self.beta = torch.zeros(batch, m, device=device)
        self.count = torch.zeros(batch, dtype=torch.long, device=device)
        self._ring = torch.zeros(batch, horizon, 5, grid.ny, grid.nx, device=device)  # sub-step stencils S(t_i)
        self._ring_n = [1] * horizon  # sub-steps of each entry (shared by the batch)
        self._ptr = 0  # next slot to write

    def reset_rows(self, mask: torch.Tensor, prior: torch.Tensor | None = None) -> None:
        """Starts the rows ``mask`` ``(B,)`` afresh, optionally with a new prior ``(B, m)`` (default uniform)."""
        if prior is not None:
            self.prior = torch.where(mask.unsqueeze(-1), prior, self.prior)
        self.pi = torch.where(mask.unsqueeze(-1), self.prior, self.pi)
        self.alpha = torch.where(mask.unsqueeze(-1), self.prior, self.alpha)
        self.beta = torch.where(mask.unsqueeze(-1), 0.0, self.beta)
        self.count = torch.where(mask, 0, self.count)
        self._ring[mask] = 0.0

    def update(
        self,
        stencil: torch.Tensor,
        substeps: int,
        block: torch.Tensor,
        detected: torch.Tensor,
        searched: torch.Tensor | None = None,
    ) -> None:
        """One pass of Algorithm 1's loop (steps 4–9).

        Args:
            stencil: ``A(t_{n-1})`` as the sub-step stencil ``(B, 5, ny, nx)`` (ignored for rows with ``n = 0``).
            substeps: Its sub-step count.
            block: The vehicle's block ``k``, shape ``(B,)`` long.
            detected: Detection at the vehicle, shape ``(B,)`` bool.
            searched: Optional fraction ``(B,)`` of block ``k`` just searched without finding the source; ``π_k`` is
                scaled by ``1 - searched`` before eq. 15.
        """
        if searched is not None:
            self.pi = _discount_block(self.pi, block, searched)
        first = self.count == 0
        a = torch.where(first.view(-1, 1, 1, 1), 0.0, stencil)
        self._ring[:, self._ptr] = a
        self._ring_n[self._ptr] = substeps
        # beta_k = sum_i Phi(t_n, t_i) e_k / (n + 1), newest A first (eq. 12-13)
        v = torch.zeros_like(self.pi)
        v.scatter_(1, block.unsqueeze(-1), 1.0)
        acc = v.clone()
        depth = min(self.horizon, int(self.count.max()))
        for j in range(depth):
            slot = (self._ptr - j) % self.horizon
            v = apply_backward(v, self._ring[:, slot], self._ring_n[slot])
            acc += v
        self._ptr = (self._ptr + 1) % self.horizon
        self.beta = acc / (self.count + 1).unsqueeze(-1)
        self.pi = update_source_probability(
            self.pi, self.beta, detected, self.epsilon_d, self.epsilon_nd, self.prior, self.update_mode
        )
        n = self.count.unsqueeze(-1).to(self.pi.dtype)
        self.alpha = (self.pi + n * apply_forward(self.alpha, a, substeps)) / (n + 1)  # eq. 8
        self.count = self.count + 1


class DenseHMMSourceMap(HMMSourceMap):
    """Reference implementation with the dense ``m × m`` matrices of eq. 7 and 14 (``O(m³)`` per step).

    Same interface and results as :class:`HMMSourceMap` with ``horizon ≥ n``; kept for tests and the benchmark.

    Attributes:
        phi: ``Φ(t_n, t_0)``, ``(B, m, m)``.
        psi: ``Ψ(t_n, t_0)``, ``(B, m, m)``.
    """

    def __init__(self, batch: int, grid: BlockGrid, **kwargs) -> None:
        kwargs["horizon"] = 1
        super().__init__(batch, grid, **kwargs)
        eye = torch.eye(grid.m, device=self.pi.device).expand(batch, -1, -1)
        self.phi = eye.clone()
        self.psi = eye.clone()

    def reset_rows(self, mask: torch.Tensor, prior: torch.Tensor | None = None) -> None:
        """Starts the rows ``mask`` afresh (``Φ = Ψ = I``)."""
        super().reset_rows(mask, prior)
        eye = torch.eye(self.grid.m, device=self.pi.device)
        self.phi[mask] = eye
        self.psi[mask] = eye

    def update(
        self,
        stencil: torch.Tensor,
        substeps: int,
        block: torch.Tensor,
        detected: torch.Tensor,
        searched: torch.Tensor | None = None,
    ) -> None:
        """Algorithm 1's loop with dense ``Φ``, ``Ψ`` (eq. 7, 14) and ``β = Ψ e_k`` (eq. 13)."""
        if searched is not None:
            self.pi = _discount_block(self.pi, block, searched)
        first = (self.count == 0).view(-1, 1, 1)
        a = dense_transition(stencil, substeps)
        n = self.count.view(-1, 1, 1).to(self.pi.dtype)
        eye = torch.eye(self.grid.m, device=self.pi.device).expand_as(a)
        self.phi = torch.where(first, eye, self.phi @ a)
        self.psi = torch.where(first, eye, (eye + n * (self.psi @ a)) / (n + 1))
        self.beta = self.psi.gather(2, block.view(-1, 1, 1).expand(-1, self.grid.m, 1)).squeeze(-1)
        self.pi = update_source_probability(
            self.pi, self.beta, detected, self.epsilon_d, self.epsilon_nd, self.prior, self.update_mode
        )
        alpha_a = torch.bmm(self.alpha.unsqueeze(1), a).squeeze(1)
        n1 = self.count.unsqueeze(-1).to(self.pi.dtype)
        self.alpha = torch.where(first.view(-1, 1), self.pi, (self.pi + n1 * alpha_a) / (n1 + 1))
        self.count = self.count + 1


class MeasuredFlowMap:
    """The flow over the blocks interpolated from the vehicle's own measurements.

    Gaussian-kernel regression with exponential forgetting: each measurement ``u`` at ``p`` adds weight
    ``w_k = exp(-|c_k - p|² / 2ℓ²)`` to block ``k``; old weight decays with time constant ``τ``. A block's estimate is
    ``(Σ w u + w₀ ū) / (Σ w + w₀)``, with ``ū`` the (forgetting) mean of all measurements, so that blocks far from
    the path see the mean flow. ``O(m)`` per step.

    Args:
        batch: Vehicles ``B``.
        centers: Block centres ``(m, 2)`` (m).
        length_scale: ``ℓ`` (m).
        memory: ``τ`` (s).
        prior_weight: ``w₀``.
    """

    def __init__(
        self,
        batch: int,
        centers: torch.Tensor,
        *,
        length_scale: float = 10.0,
        memory: float = 60.0,
        prior_weight: float = 0.1,
    ) -> None:
        if length_scale <= 0 or memory <= 0 or prior_weight <= 0:
            raise ValueError(
                f"length_scale, memory and prior_weight must be > 0, got {length_scale}, {memory}, {prior_weight}"
            )
        self.centers = centers
        self.length_scale, self.memory, self.prior_weight = length_scale, memory, prior_weight
        m, dev = centers.shape[0], centers.device
        self.wsum = torch.zeros(batch, m, device=dev)
        self.usum = torch.zeros(batch, m, 2, device=dev)
        self.msum = torch.zeros(batch, 2, device=dev)
        self.mcount = torch.zeros(batch, 1, device=dev)

    def reset_rows(self, mask: torch.Tensor) -> None:
        """Forgets the measurements of rows ``mask`` ``(B,)``."""
        for t in (self.wsum, self.usum, self.msum, self.mcount):
            t[mask] = 0.0

    def update(self, position: torch.Tensor, flow: torch.Tensor, dt: float) -> torch.Tensor:
        """Adds a measurement per row and returns the block estimates.

        Args:
            position: Where the flow was measured (m), ``(B, 2)``.
            flow: The measured flow (m/s), ``(B, 2)``.
            dt: Time since the previous measurement (s).

        Returns:
            Flow per block (m/s), ``(B, m, 2)``.
        """
        lam = math.exp(-dt / self.memory)
        d2 = (self.centers.unsqueeze(0) - position.unsqueeze(1)).square().sum(-1)
        w = torch.exp(-d2 / (2 * self.length_scale**2))
        self.wsum = lam * self.wsum + w
        self.usum = lam * self.usum + w.unsqueeze(-1) * flow.unsqueeze(1)
        self.msum = lam * self.msum + flow
        self.mcount = lam * self.mcount + 1.0
        mean = (self.msum / self.mcount.clamp_min(1e-9)).unsqueeze(1)
        w0 = self.prior_weight
        return (self.usum + w0 * mean) / (self.wsum + w0).unsqueeze(-1)


#: :class:`DPExpert` keyword arguments for Algorithm 1 as printed in the paper (registry name ``dp-paper``).
PAPER_CONFIG: dict[str, object] = {
    "update": "paper",
    "target": "alpha",
    "search_update": False,
    "epsilon_d": 0.5,
    "epsilon_nd": 0.05,
}


class DPExpert(PlumePolicy):
    """Algorithm 1 as a policy: update the source-likelihood maps, head for ``argmax α``.

    Reads ``position``, ``flow``, ``detection`` (and ``is_init`` or ``time`` for episode starts); writes ``action``.
    The maps of the last step are exposed for plots: :attr:`pi`, :attr:`alpha` (``(B, m)``, reshape to
    ``(B, ny, nx)``), :attr:`flow_map` and :attr:`target`.

    Args:
        env: The env the policy runs in (a :class:`~plume_rl.envs.PlumeTracingEnv` or a ``TransformedEnv`` of one).
        blocks: ``(nx, ny)`` blocks over the region (default 20 × 20, 5 m blocks on ``paper``).
        oracle_flow: Use the true flow at the block centres instead of the measured one.
        diffusivity: Chemical diffusivity in ``A(t)`` (m²/s), on top of the upwind scheme's own.
        horizon: Steps of history in ``β`` (s / dt); default: the time the mean flow takes to cross the region.
        epsilon_d: ``ε_d`` of eq. 15.
        epsilon_nd: ``ε_nd`` of eq. 15.
        prior: ``uniform`` over the region, or ``source_box``: uniform over the scenario's ``source`` box.
        length_scale: Flow interpolation length (m), see :class:`MeasuredFlowMap`.
        memory: Flow interpolation memory (s).
        target: Head for ``argmax α`` (``alpha``, step 10 of Algorithm 1) or for ``argmax π`` (``pi``, the most likely
            source block).
        update: The ``π`` update, ``paper`` (eq. 15) or ``bayes`` (:func:`update_source_probability`).
        search_update: Use the information in *not* having found the source (an addition to the paper, see below).
        dense: Use :class:`DenseHMMSourceMap` (reference, slow).

    **Two configurations.** :data:`PAPER_CONFIG` is Algorithm 1 as printed: eq. 15 as the ``π`` update and
    ``argmax α`` as the target. On ``paper`` it parks the vehicle: eq. 13 gives the vehicle's own block the largest
    share of ``β`` on every detection, and ``α``, the time-averaged spread of ``π`` downstream, peaks where the
    vehicle already is (the paper reports 13 % success; the numbers here are in ``docs/baselines.md``). The defaults
    (registry name ``dp``) keep the maps, ``A(t)``, ``α``, ``Φ``, ``Ψ`` and ``β`` of Section IV and change three
    things, each measured to matter:

    * **not found here** (``search_update``): the episode ends when the vehicle passes within ``success_radius``
      ``r`` of the source, so every step that does not end it says that the source is not in the swath just swept,
      of area about ``2 r v dt``; the vehicle's block has ``π_k`` scaled by ``1 - 2 r v dt / (dx dy)``;
    * the multiplicative ``bayes`` update of ``π`` (detections from different places intersect);
    * the target ``argmax π`` (the most likely source block) instead of ``argmax α``.
    """

    def __init__(
        self,
        env: EnvBase,
        *,
        blocks: tuple[int, int] = (20, 20),
        oracle_flow: bool = False,
        diffusivity: float = 0.5,
        horizon: int | None = None,
        epsilon_d: float = 0.05,
        epsilon_nd: float = 0.005,
        prior: Literal["uniform", "source_box"] = "uniform",
        length_scale: float = 10.0,
        memory: float = 60.0,
        search_update: bool = True,
        target: Literal["alpha", "pi"] = "pi",
        update: Literal["paper", "bayes"] = "bayes",
        dense: bool = False,
    ) -> None:
        super().__init__()
        if target not in ("alpha", "pi"):
            raise ValueError(f"target must be 'alpha' or 'pi', got {target!r}")
        self.target_map = target
        if prior not in ("uniform", "source_box"):
            raise ValueError(f"prior must be 'uniform' or 'source_box', got {prior!r}")
        if diffusivity < 0:
            raise ValueError(f"diffusivity must be >= 0, got {diffusivity}")
        self.base_env = getattr(env, "base_env", env)
        sc = self.base_env.scenario
        self.scenario = sc
        self.grid = BlockGrid(sc.rect, int(blocks[0]), int(blocks[1]))
        self.batch = int(env.batch_size[0])
        self.device = self.base_env.device
        self.oracle_flow, self.diffusivity, self.prior_kind = oracle_flow, diffusivity, prior
        if horizon is None:
            crossing = max(sc.rect.width, sc.rect.height) / max(sc.flow.speed, 1e-3)
            horizon = max(1, math.ceil(crossing / sc.dt))
        self.centers = self.grid.centers(self.device)
        cls = DenseHMMSourceMap if dense else HMMSourceMap
        self.map = cls(
            self.batch,
            self.grid,
            horizon=horizon,
            epsilon_d=epsilon_d,
            epsilon_nd=epsilon_nd,
            update=update,
            device=self.device,
        )
        self.flow_estimator = MeasuredFlowMap(self.batch, self.centers, length_scale=length_scale, memory=memory)
        self.flow_map = torch.zeros(self.batch, self.grid.m, 2, device=self.device)
        self.target = torch.zeros(self.batch, 2, device=self.device)
        self._prior = self._make_prior()
        swath = 2 * sc.success_radius * sc.vehicle_speed * sc.dt / (self.grid.dx * self.grid.dy)
        self.searched_fraction = min(1.0, swath) if search_update else 0.0

    def _make_prior(self) -> torch.Tensor:
        m = self.grid.m
        if self.prior_kind == "uniform":
            p = torch.full((m,), 1.0 / m, device=self.device)
        else:
            box = self.scenario.source
            c = self.centers
            inside = (c[:, 0] >= box.x[0]) & (c[:, 0] <= box.x[1]) & (c[:, 1] >= box.y[0]) & (c[:, 1] <= box.y[1])
            if not inside.any():  # a box smaller than a block: the block that holds its centre
                idx = self.grid.index(torch.tensor([sum(box.x) / 2, sum(box.y) / 2], device=self.device))
                inside[idx] = True
            p = inside.float() / inside.sum()
        return p.expand(self.batch, m).clone()

    @property
    def pi(self) -> torch.Tensor:
        """``π``, source probability per block, ``(B, m)``."""
        return self.map.pi

    @property
    def alpha(self) -> torch.Tensor:
        """``α``, plume likelihood per block, ``(B, m)``."""
        return self.map.alpha

    def reset_rows(self, mask: torch.Tensor, tensordict: TensorDictBase) -> None:
        """Restarts the maps and the flow estimate of rows ``mask``."""
        self.map.reset_rows(mask.to(self.device), self._prior)
        self.flow_estimator.reset_rows(mask.to(self.device))

    def _flow_over_blocks(self, position: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
        if not self.oracle_flow:
            return self.flow_estimator.update(position, flow, self.scenario.dt)
        env = self.base_env
        k = env.vehicles_per_plume
        pts = self.centers.expand(env.num_plumes, -1, -1)
        return env.flow_at(pts).repeat_interleave(k, dim=0)

    def act(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Steps 4–10 of Algorithm 1; returns the heading to the target block (rad), ``(B, 1)``."""
        pos = tensordict.get("position").to(self.device)
        flow = tensordict.get("flow").to(self.device)
        detected = tensordict.get("detection").reshape(-1).to(self.device) > 0.5
        if pos.shape[0] != self.batch:
            raise ValueError(f"DPExpert was built for a batch of {self.batch}, got {pos.shape[0]}")
        self.flow_map = self._flow_over_blocks(pos, flow)
        stencil, n = transition_stencil(self.flow_map, self.grid, self.scenario.dt, self.diffusivity)
        searched = None
        if self.searched_fraction > 0:
            searched = torch.full((self.batch,), self.searched_fraction, device=self.device)
        self.map.update(stencil, n, self.grid.index(pos), detected, searched)
        # step 10, ties (e.g. under a uniform prior) to the nearest block
        alpha = self.map.alpha if self.target_map == "alpha" else self.map.pi
        dist = (self.centers.unsqueeze(0) - pos.unsqueeze(1)).norm(dim=-1)
        diag = math.hypot(self.scenario.rect.width, self.scenario.rect.height)
        score = alpha * (1.0 - 1e-3 * dist / diag)
        self.target = self.centers[score.argmax(dim=-1)]
        return heading_towards(pos, self.target)
