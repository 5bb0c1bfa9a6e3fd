"""Policies that need no training, and the policy contract every policy (trained or not) follows.

* reactive baselines: :class:`UpflowPolicy`, :class:`RandomHeadingPolicy`;
* classical plume tracers: :class:`SurgeCastPolicy` (moth-inspired), :class:`InfotaxisPolicy`;
* the paper's DP expert (Algorithm 1): :class:`DPExpert`;
* :func:`resolve_policy`: a policy by name (``plume-rl evaluate upflow dp ...``) or by trained-policy file.
"""

from plume_rl.policies.base import POLICY_IN_KEYS, PlumePolicy, episode_starts, heading_towards
from plume_rl.policies.baselines import RandomHeadingPolicy, UpflowPolicy
from plume_rl.policies.blocks import BlockGrid
from plume_rl.policies.dp_expert import DPExpert
from plume_rl.policies.infotaxis import InfotaxisPolicy
from plume_rl.policies.registry import POLICY_NAMES, PolicySpec, resolve_policy
from plume_rl.policies.surge_cast import SurgeCastPolicy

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
