"""The contract every plume-tracing policy follows, trained or not.

A policy is a TensorDict module that reads the env's tensordict (the base env's keys, or the standard transform
stack's, which keeps them) and writes ``action``, the heading (rad). Stateful policies (the DP expert, surge/cast,
infotaxis) keep per-vehicle state and reset the rows whose episode starts: those with ``is_init`` set, or, on the
bare env, ``time == 0``. One rollout and one evaluation path thus serve every policy.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["POLICY_IN_KEYS", "PlumePolicy", "episode_starts", "heading_towards"]

#: The base env's observation keys a model-based policy may read.
POLICY_IN_KEYS: list[str] = ["position", "heading", "flow", "concentration", "detection", "time"]


def episode_starts(tensordict: TensorDictBase) -> torch.Tensor:
    """Which rows of ``tensordict`` start an episode, shape ``(B,)`` bool.

    Uses ``is_init`` (written by ``InitTracker``) when present, else ``time == 0`` (the bare env's reset time).
    """
    init = tensordict.get("is_init", None)
    if init is not None:
        return init.reshape(init.shape[0], -1)[:, 0].bool()
    t = tensordict.get("time")
    return t.reshape(t.shape[0], -1)[:, 0] <= 0.0


def heading_towards(position: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Heading (rad) from ``position`` to ``target`` (both ``(B, 2)``, m), shape ``(B, 1)``."""
    d = target - position
    return torch.atan2(d[:, 1:2], d[:, 0:1])


class PlumePolicy(TensorDictModuleBase):
    """Base class of the stateful model-based policies.

    Subclasses implement :meth:`reset_rows` (forget the episodes of the masked rows) and :meth:`act` (return the
    heading ``(B, 1)``); :meth:`forward` calls ``reset_rows`` on episode starts (:func:`episode_starts`), then
    ``act``, and writes ``action``.
    """

    in_keys: list[str] = list(POLICY_IN_KEYS)
    out_keys: list[str] = ["action"]

    def reset_rows(self, mask: torch.Tensor, tensordict: TensorDictBase) -> None:
        """Resets the state of rows ``mask`` ``(B,)`` whose episode starts in ``tensordict``."""
        raise NotImplementedError

    def act(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The heading (rad) of every row, shape ``(B, 1)``."""
        raise NotImplementedError

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Resets the rows that start an episode, then writes ``action``."""
        starts = episode_starts(tensordict)
        if starts.any():
            self.reset_rows(starts, tensordict)
        tensordict.set("action", self.act(tensordict))
        return tensordict
