"""Policies that need no training, and the policy contract every policy (trained or not) follows.

* reactive baselines: :class:`UpflowPolicy`, :class:`RandomHeadingPolicy`;
* classical plume tracers: :class:`SurgeCastPolicy` (moth-inspired), :class:`InfotaxisPolicy`;
* the paper's DP expert (Algorithm 1): :class:`DPExpert`;
* :func:`resolve_policy`: a policy by name (``plume-rl evaluate upflow dp ...``) or by trained-policy file.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from plume_rl.policies.base import POLICY_IN_KEYS, PlumePolicy, episode_starts, heading_towards
    from plume_rl.policies.baselines import RandomHeadingPolicy, UpflowPolicy
    from plume_rl.policies.blocks import BlockGrid
    from plume_rl.policies.dp_expert import DPExpert
    from plume_rl.policies.infotaxis import InfotaxisPolicy
    from plume_rl.policies.registry import POLICY_NAMES, PolicySpec, resolve_policy
    from plume_rl.policies.surge_cast import SurgeCastPolicy

#: Where each public name lives; loaded on first use, so that the registry's names come without torch (the CLI's
#: help lists them).
_WHERE = {
    "POLICY_IN_KEYS": "base",
    "PlumePolicy": "base",
    "episode_starts": "base",
    "heading_towards": "base",
    "RandomHeadingPolicy": "baselines",
    "UpflowPolicy": "baselines",
    "BlockGrid": "blocks",
    "DPExpert": "dp_expert",
    "InfotaxisPolicy": "infotaxis",
    "POLICY_NAMES": "registry",
    "PolicySpec": "registry",
    "resolve_policy": "registry",
    "SurgeCastPolicy": "surge_cast",
}

__all__ = [
    "POLICY_IN_KEYS",
    "POLICY_NAMES",
    "BlockGrid",
    "DPExpert",
    "InfotaxisPolicy",
    "PlumePolicy",
    "PolicySpec",
    "RandomHeadingPolicy",
    "SurgeCastPolicy",
    "UpflowPolicy",
    "episode_starts",
    "heading_towards",
    "resolve_policy",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(f"plume_rl.policies.{_WHERE[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'plume_rl.policies' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
