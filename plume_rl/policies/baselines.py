"""Reactive baseline policies, written as TensorDict modules so ``env.rollout(policy=...)`` takes them as they are."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from plume_rl.physics.geometry import upflow_heading

__all__ = ["RandomHeadingPolicy", "UpflowPolicy"]


class UpflowPolicy(TensorDictModuleBase):
    """Heads straight against the local flow (the "navigate upflow" prior of the paper's Section VI-D).

    Reads ``flow`` ``(B, 2)`` and writes ``action`` ``(B, 1)``, the heading ``atan2(-u_y, -u_x)`` (rad).
    """

    in_keys = ["flow"]
    out_keys = ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the upflow heading."""
        flow = tensordict.get("flow")
        tensordict.set("action", upflow_heading(flow, keepdim=True))
        return tensordict


class RandomHeadingPolicy(TensorDictModuleBase):
    """A uniformly random heading every step, from its own generator.

    Args:
        seed: Seed of the policy's generator.
    """

    in_keys = ["flow"]
    out_keys = ["action"]

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes a random heading in ``[-π, π)``."""
        flow = tensordict.get("flow")
        # drawn on the CPU, then moved: the same headings on any device
        u = torch.rand(flow.shape[:-1] + (1,), generator=self.generator, device="cpu").to(flow.device)
        tensordict.set("action", (2 * u - 1) * math.pi)
        return tensordict
