"""Privileged entries for training only: what the simulator knows and the vehicle cannot measure.

:class:`SourceOffset` gives an asymmetric critic (Pinto et al. 2018) the source's position relative to the vehicle.
The critic reads it beside the observation history, so it is a critic of history *and* state, the form that keeps
the actor's policy gradient unbiased in a POMDP (Baisero & Amato 2022). Only networks used in training alone (a
critic) may read it: policies, policy files, demonstrations and evaluations never carry it.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["SOURCE_OFFSET_KEY", "SourceOffset"]

#: The entry :class:`SourceOffset` writes.
SOURCE_OFFSET_KEY = "source_offset"


class SourceOffset(Transform):
    """``source_offset`` ``(B, 2)``: ``(source − position) / scale``, from ``("truth", "source")`` and ``position``.

    Stateless: it is written at every reset and step from the entries of the same tensordict.

    Args:
        scale: Length that brings the offset to order one (m), e.g. half the region's larger side.
    """

    def __init__(self, scale: float) -> None:
        if not scale > 0:
            raise ValueError(f"SourceOffset.scale must be > 0 (m), got {scale}")
        super().__init__(in_keys=[("truth", "source"), "position"], out_keys=[SOURCE_OFFSET_KEY])
        self.scale = float(scale)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        offset = (next_tensordict.get(("truth", "source")) - next_tensordict.get("position")) / self.scale
        next_tensordict.set(SOURCE_OFFSET_KEY, offset)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Adds ``source_offset``."""
        observation_spec[SOURCE_OFFSET_KEY] = Unbounded(
            shape=(*observation_spec.shape, 2), dtype=torch.float32, device=observation_spec.device
        )
        return observation_spec
