"""Importable builders of small trained-policy modules for the policy-file tests (imported as ``_policy_builders``)."""

from __future__ import annotations

from tensordict.nn import TensorDictModule
from torch import nn


def mlp_policy(in_key: str = "observation", in_dim: int = 9, hidden: int = 16) -> TensorDictModule:
    """A small MLP from ``in_key`` ``(B, in_dim)`` to ``action`` ``(B, 1)`` (rad; the env wraps it into ``[-π, π]``)."""
    net = nn.Sequential(nn.Linear(in_dim, hidden), nn.Tanh(), nn.Linear(hidden, 1))
    return TensorDictModule(net, in_keys=[in_key], out_keys=["action"])


def not_a_module() -> object:
    """A builder that returns something other than a TensorDict module."""
    return object()
