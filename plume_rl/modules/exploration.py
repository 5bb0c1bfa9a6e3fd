"""Exploration modules for the deterministic actors (DDPG, recurrent DDPG).

Each is a TorchRL exploration module: put it after the actor (``TensorDictSequential(actor, explore)``), call
``explore.step(frames)`` once per collected batch to anneal it, and it adds no noise under
``set_exploration_type(ExplorationType.DETERMINISTIC)`` (evaluation, and the losses).

* :func:`gaussian_exploration`: additive Gaussian noise on the heading, annealed (TorchRL's
  ``AdditiveGaussianModule``, the heading wrapped back into ``[-π, π]`` instead of clipped).
* :func:`ou_exploration`: Ornstein-Uhlenbeck noise (TorchRL's ``OrnsteinUhlenbeckProcessModule``; its noise resets
  at ``is_init`` and the heading is clipped to the action spec).
* :class:`PlumeEpsilonGreedy`: the paper's modified ε-greedy (Section VI-D): no noise while the vehicle is in the
  plume, noise once it has lost the plume for a while.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule

from plume_rl.physics.geometry import wrap_angle

__all__ = ["HeadingGaussianModule", "PlumeEpsilonGreedy", "gaussian_exploration", "ou_exploration", "wrap_heading"]


def wrap_heading(heading: torch.Tensor) -> torch.Tensor:
    """Wraps headings (rad) into ``[-π, π)`` (:func:`plume_rl.physics.geometry.wrap_angle`)."""
    return wrap_angle(heading)


def _exploring() -> bool:
    """Whether the current exploration type asks for noise (``RANDOM`` or unset, as TorchRL's modules)."""
    kind = exploration_type()
    return kind is None or kind is ExplorationType.RANDOM


def _anneal(value: torch.Tensor, init: torch.Tensor, end: torch.Tensor, num_steps: int, frames: int) -> None:
    """Moves ``value`` ``frames`` linear steps from ``init`` towards ``end`` (over ``num_steps`` steps), in place."""
    if num_steps <= 0:
        value.copy_(end)
        return
    delta = (init - end) / num_steps * frames
    value.copy_(torch.maximum(end, value - delta) if init >= end else torch.minimum(end, value - delta))


class HeadingGaussianModule(AdditiveGaussianModule):
    """``AdditiveGaussianModule`` for headings: the noisy heading is wrapped into ``[-π, π]`` rather than clipped.

    Clipping would pile the noise of headings near ``±π`` (downstream, with a flow along +x) on the bound.
    :meth:`step` anneals in closed form (TorchRL's loops once per frame).
    """

    def _add_noise(self, action: torch.Tensor) -> torch.Tensor:
        noise = torch.randn(action.shape, device=action.device, dtype=action.dtype) * self.std + self.mean
        return wrap_heading(action + noise * self.sigma)

    def step(self, frames: int = 1) -> None:
        """Anneals sigma by ``frames`` steps (linear from ``sigma_init`` to ``sigma_end``)."""
        _anneal(self.sigma.data, self.sigma_init, self.sigma_end, self.annealing_num_steps, frames)


def gaussian_exploration(
    spec: TensorSpec,
    sigma_init: float = 1.0,
    sigma_end: float = 0.1,
    annealing_num_steps: int = 100_000,
    *,
    action_key: NestedKey = "action",
) -> HeadingGaussianModule:
    """Additive Gaussian heading noise, ``N(0, sigma²)`` rad, sigma annealed linearly.

    Args:
        spec: The action spec (``env.action_spec_unbatched`` or ``env.action_spec``).
        sigma_init: Initial noise standard deviation (rad).
        sigma_end: Final noise standard deviation (rad).
        annealing_num_steps: Frames over which sigma goes from ``sigma_init`` to ``sigma_end``.
        action_key: The action entry.

    Returns:
        The module; call ``step(frames)`` after each batch.
    """
    return HeadingGaussianModule(
        spec,
        sigma_init=float(sigma_init),
        sigma_end=float(sigma_end),
        annealing_num_steps=annealing_num_steps,
        action_key=action_key,
    )


def ou_exploration(
    spec: TensorSpec,
    eps_init: float = 1.0,
    eps_end: float = 0.1,
    annealing_num_steps: int = 100_000,
    *,
    theta: float = 0.15,
    sigma: float = 0.5,
    dt: float = 1.0,
    action_key: NestedKey = "action",
) -> OrnsteinUhlenbeckProcessModule:
    """Ornstein-Uhlenbeck heading noise (temporally correlated), its scale ``eps`` annealed linearly.

    The noise state travels in the tensordict (``_ou_prev_noise``, ``_ou_steps``) and restarts where ``is_init``
    is set; the noisy heading is clipped to ``spec``.

    Args:
        spec: The action spec.
        eps_init: Initial noise scale.
        eps_end: Final noise scale.
        annealing_num_steps: Frames over which eps goes from ``eps_init`` to ``eps_end``.
        theta: Mean-reversion rate of the process.
        sigma: Diffusion of the process (rad per ``sqrt(dt)``).
        dt: Time step of the process.
        action_key: The action entry.

    Returns:
        TorchRL's ``OrnsteinUhlenbeckProcessModule``; call ``step(frames)`` after each batch.
    """
    return OrnsteinUhlenbeckProcessModule(
        spec,
        eps_init=eps_init,
        eps_end=eps_end,
        annealing_num_steps=annealing_num_steps,
        theta=theta,
        sigma=sigma,
        dt=dt,
        action_key=action_key,
    )


class PlumeEpsilonGreedy(TensorDictModuleBase):
    """The paper's modified ε-greedy exploration (Section VI-D): noise only once the vehicle has lost the plume.

    A row is *in the plume* if it detected within the last ``calm_after`` seconds; its action is left untouched.
    On the other rows the heading gets Gaussian noise ``N(0, sigma²)`` and, with probability ``eps``, is replaced by
    a uniform random heading. With ``correlation_steps`` ``τ > 0`` the Gaussian noise is correlated in time, an AR(1)
    (discretised Ornstein-Uhlenbeck) process per row, ``n_t = ρ n_{t−1} + √(1 − ρ²) ξ_t``, ``ρ = exp(−1/τ)``,
    of stationary standard deviation ``sigma``, drawn afresh where ``is_init`` is set: a lost vehicle then holds an
    offset heading for about ``τ`` steps, legs rather than a jitter. ``eps`` and ``sigma`` anneal linearly over
    ``annealing_num_steps`` frames (:meth:`step`). Nothing is changed under ``ExplorationType.DETERMINISTIC`` (or
    ``MODE`` / ``MEAN``). The output heading is wrapped into ``[-π, π]``.

    The time since the last detection is read from ``since_key`` (``time_since_detection``, written by
    :class:`~plume_rl.transforms.PlumeFeatures` in the standard stack). Where that entry is missing (the bare env),
    the module tracks it from ``detection`` and ``time``, per row, restarting where ``is_init`` is set (or, without
    ``is_init``, where ``time`` is 0).

    Args:
        spec: The action spec (unused but for the device; kept for symmetry with TorchRL's modules).
        eps_init: Initial probability of a uniform random heading on lost rows.
        eps_end: Final probability.
        sigma_init: Initial standard deviation (rad) of the Gaussian noise on lost rows.
        sigma_end: Final standard deviation (rad).
        annealing_num_steps: Frames over which ``eps`` and ``sigma`` anneal.
        calm_after: Seconds after a detection during which no noise is added.
        correlation_steps: Correlation time ``τ`` of the Gaussian noise (steps); 0: independent at every step.
        action_key: The action entry.
        since_key: The time-since-detection entry (s).
        detection_key: The detection entry (fallback).
        time_key: The episode time entry (s, fallback).
        is_init_key: The episode-start flag (fallback).
    """

    def __init__(
        self,
        spec: TensorSpec | None = None,
        *,
        eps_init: float = 0.2,
        eps_end: float = 0.02,
        sigma_init: float = 1.0,
        sigma_end: float = 0.1,
        annealing_num_steps: int = 100_000,
        calm_after: float = 5.0,
        correlation_steps: float = 0.0,
        action_key: NestedKey = "action",
        since_key: NestedKey = "time_since_detection",
        detection_key: NestedKey = "detection",
        time_key: NestedKey = "time",
        is_init_key: NestedKey = "is_init",
    ) -> None:
        if not 0.0 <= eps_end <= eps_init <= 1.0:
            raise ValueError(f"need 0 <= eps_end <= eps_init <= 1, got eps_init={eps_init}, eps_end={eps_end}")
        if not 0.0 <= sigma_end <= sigma_init:
            raise ValueError(f"need 0 <= sigma_end <= sigma_init, got {sigma_init}, {sigma_end}")
        if calm_after < 0:
            raise ValueError(f"calm_after must be >= 0, got {calm_after}")
        if not correlation_steps >= 0:
            raise ValueError(f"correlation_steps must be >= 0, got {correlation_steps}")
        super().__init__()
        self.action_key = action_key
        self.since_key = since_key
        self.detection_key = detection_key
        self.time_key = time_key
        self.is_init_key = is_init_key
        self.in_keys = [action_key, since_key]
        self.out_keys = [action_key]
        self.spec = spec if spec is None or isinstance(spec, Composite) else Composite({action_key: spec})
        self.calm_after = float(calm_after)
        self.rho = math.exp(-1.0 / correlation_steps) if correlation_steps > 0 else 0.0
        self.annealing_num_steps = int(annealing_num_steps)
        for name, value in (
            ("eps_init", eps_init),
            ("eps_end", eps_end),
            ("eps", eps_init),
            ("sigma_init", sigma_init),
            ("sigma_end", sigma_end),
            ("sigma", sigma_init),
        ):
            self.register_buffer(name, torch.tensor(float(value)))
        self._last_detection: torch.Tensor | None = None  # (B, 1) s, fallback tracking only
        self._noise: torch.Tensor | None = None  # the AR(1) state of each row (unit variance), if correlated

    def step(self, frames: int = 1) -> None:
        """Anneals ``eps`` and ``sigma`` by ``frames`` frames."""
        _anneal(self.eps.data, self.eps_init, self.eps_end, self.annealing_num_steps, frames)
        _anneal(self.sigma.data, self.sigma_init, self.sigma_end, self.annealing_num_steps, frames)

    def time_since_detection(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The time (s) since each row's last detection, shaped like the action's batch plus ``(1,)``."""
        since = tensordict.get(self.since_key, None)
        if since is not None:
            return since
        t = tensordict.get(self.time_key)
        detected = tensordict.get(self.detection_key) > 0.5
        init = tensordict.get(self.is_init_key, None)
        start = init.bool() if init is not None else t <= 0.0
        last = self._last_detection
        if last is None or last.shape != t.shape:
            last = t.clone()
        last = torch.where(start | detected, t, last)
        self._last_detection = last
        return t - last

    def lost(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Which rows have been without a detection for longer than ``calm_after``, bool like ``action``."""
        action = tensordict.get(self.action_key)
        return (self.time_since_detection(tensordict) > self.calm_after).expand_as(action)

    def gaussian_noise(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        """Unit-variance noise like ``action``: white, or the rows' AR(1) processes one step on."""
        xi = torch.randn_like(action)
        if self.rho == 0.0:
            return xi
        prev, init = self._noise, tensordict.get(self.is_init_key, None)
        if prev is None or prev.shape != xi.shape:
            noise = xi  # a fresh batch starts from the stationary distribution
        else:
            noise = self.rho * prev + math.sqrt(1.0 - self.rho**2) * xi
            if init is not None:  # so does every new episode
                noise = torch.where(init.bool().expand_as(xi), xi, noise)
        self._noise = noise
        return noise

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Adds noise to the headings of the rows that lost the plume (in ``RANDOM`` exploration only)."""
        if not _exploring():
            return tensordict
        action = tensordict.get(self.action_key)
        lost = self.lost(tensordict)
        noisy = action + self.gaussian_noise(tensordict, action) * self.sigma
        uniform = (torch.rand_like(action) * 2.0 - 1.0) * math.pi
        replace = torch.rand_like(action) < self.eps
        noisy = wrap_heading(torch.where(replace, uniform, noisy))
        tensordict.set(self.action_key, torch.where(lost, noisy, action))
        return tensordict
