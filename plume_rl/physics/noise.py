"""Coloured noise: a second-order linear stochastic differential equation driven by white noise.

For each independent channel the state is ``(x, ẋ)`` and

.. math:: \\ddot x + 2\\zeta\\omega\\dot x + \\omega^2 x = g\\,\\omega^2\\,\\xi(t),

with :math:`\\xi` unit white noise. It is integrated by semi-implicit Euler-Maruyama (rate first, then position),
so the random increment scales with :math:`\\sqrt{h}` and the statistics barely depend on the step (pompy's
default scales it with ``h``, which makes the noise level depend on the time step). The stationary variance is
:math:`g^2\\omega / (4\\zeta)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["ColouredNoise"]


@dataclass(frozen=True)
class ColouredNoise:
    """Parameters of the coloured noise (defaults: pompy's damping and bandwidth).

    Attributes:
        gain: Gain ``g`` (units of the noise, e.g. m/s).
        damping: Damping ratio ``ζ`` (dimensionless).
        bandwidth: Natural angular frequency ``ω`` (rad/s).
    """

    gain: float = 1.0
    damping: float = 0.1
    bandwidth: float = 0.2

    def __post_init__(self) -> None:
        if self.damping <= 0 or self.bandwidth <= 0 or self.gain < 0:
            raise ValueError(f"ColouredNoise needs damping > 0, bandwidth > 0 and gain >= 0, got {self}")

    def stationary_std(self) -> float:
        """Standard deviation of ``x`` in the stationary state, ``g sqrt(ω / (4ζ))``."""
        return self.gain * math.sqrt(self.bandwidth / (4.0 * self.damping))

    def init(self, shape: tuple[int, ...], *, generator: torch.Generator, device: torch.device) -> torch.Tensor:
        """Draws states from the stationary distribution, shape ``(*shape, 2)`` holding ``(x, ẋ)``.

        In the stationary state ``x`` and ``ẋ`` are uncorrelated and ``std(ẋ) = ω std(x)``.
        """
        z = torch.randn(*shape, 2, generator=generator, device=device)
        std = self.stationary_std()
        return z * torch.tensor([std, std * self.bandwidth], device=device)

    def step(self, state: torch.Tensor, h: float, *, generator: torch.Generator) -> torch.Tensor:
        """One Euler-Maruyama step of ``h`` seconds."""
        xi = torch.randn(state.shape[:-1], generator=generator, device=state.device)
        return self.advance(state, h, xi)

    def advance(self, state: torch.Tensor, h: float, xi: torch.Tensor) -> torch.Tensor:
        """One Euler-Maruyama step of ``h`` seconds driven by given unit normals ``xi`` (shape ``state.shape[:-1]``).

        The pure core of :meth:`step` (which draws ``xi`` from its generator):
        ``ẋ' = ẋ + h (-ω² x - 2ζω ẋ) + g ω² √h ξ`` and then ``x' = x + h ẋ'`` (semi-implicit Euler: the fully explicit
        update inflates the stationary variance by about ``hω/(2ζ)``, 22% at the paper's sub-step). Written with
        few, fusable operations so that it is cheap eagerly at small batches and traces cleanly under
        ``torch.compile``.
        """
        x, xd = state[..., 0], state[..., 1]
        w, z = self.bandwidth, self.damping
        xd_new = torch.add(xd * (1.0 - 2.0 * h * z * w), x, alpha=-h * w**2)
        xd_new = xd_new.add_(xi, alpha=self.gain * w**2 * math.sqrt(h))
        x_new = torch.add(x, xd_new, alpha=h)  # semi-implicit: the position uses the new rate
        return torch.stack([x_new, xd_new], dim=-1)
