"""Pure, batched plume physics: flows, filaments, sensors and recorded fields.

Everything here works on tensors with a leading batch dimension of independent plumes, takes its randomness from an
explicit :class:`torch.Generator`, and knows nothing about TorchRL. Models hold configuration only: everything that
changes during a run is in the state TensorDict they return.
"""

from __future__ import annotations

from typing import Protocol

import torch
from tensordict import TensorDict

from plume_rl.physics.filaments import FilamentParams, FilamentPlume
from plume_rl.physics.flow import FarrellFlow, Flow, UniformFlow
from plume_rl.physics.gaussian_sum import gaussian_concentration
from plume_rl.physics.geometry import draw_sources, upflow_heading, wrap_angle
from plume_rl.physics.grid import Rect, bilinear
from plume_rl.physics.noise import ColouredNoise
from plume_rl.physics.recorded import RecordedFlow, RecordedPlume, Recording, load_recording, save_recording

__all__ = [
    "ColouredNoise",
    "FarrellFlow",
    "FilamentParams",
    "FilamentPlume",
    "Flow",
    "PlumeModel",
    "RecordedFlow",
    "RecordedPlume",
    "Recording",
    "Rect",
    "UniformFlow",
    "bilinear",
    "draw_sources",
    "gaussian_concentration",
    "load_recording",
    "save_recording",
    "upflow_heading",
    "wrap_angle",
]


class PlumeModel(Protocol):
    """What the environment needs from a plume backend (simulated filaments or a recording)."""

    region: Rect
    spin_up_time: float  # seconds a new plume must run before use (0 for recordings)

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
        """``batch`` new plumes, ready at ``t = 0`` (or not yet spun up, if ``spin_up`` is false).

        ``alongside`` is a state of running plumes the new ones will be batched with (their rows copied into it or
        concatenated to it); a model whose rows must agree on something batch-wide (the filament ring's write slot)
        makes the new plumes agree with it.
        """
        ...

    def step(self, state: TensorDict, dt: float, *, generator: torch.Generator) -> TensorDict:
        """Advances the plumes by ``dt`` seconds; a pure function of ``state`` and ``generator``."""
        ...

    def concentration(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Concentration at ``points`` ``(B, P, 2)``, shape ``(B, P)``."""
        ...

    def velocity(self, state: TensorDict, points: torch.Tensor) -> torch.Tensor:
        """Flow velocity (m/s) at ``points`` ``(B, P, 2)``, shape ``(B, P, 2)``."""
        ...

    def mean_velocity(self, state: TensorDict) -> torch.Tensor:
        """Mean flow of each plume (m/s), shape ``(B, 2)``."""
        ...

    def source(self, state: TensorDict) -> torch.Tensor:
        """Source positions (m), shape ``(B, 2)``."""
        ...
