"""plume-rl: TorchRL-native plume tracing for autonomous underwater vehicles.

``import plume_rl`` is light: it registers the Gymnasium env and loads the rest (torch, torchrl) on first use of
:func:`make_env` and the other names below, so that ``plume-rl --help`` and ``gymnasium.make`` start fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from plume_rl.registration import register_gym_envs

if TYPE_CHECKING:
    from plume_rl.envs import OUTCOMES, PlumeTracingEnv, Scenario, available_scenarios, load_scenario, make_env

__all__ = [
    "OUTCOMES",
    "PlumeTracingEnv",
    "Scenario",
    "available_scenarios",
    "load_scenario",
    "make_env",
    "register_gym_envs",
]
__version__ = "0.1.0"

#: The names loaded on first use, from ``plume_rl.envs``.
_LAZY = frozenset(__all__) - {"register_gym_envs"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module("plume_rl.envs"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'plume_rl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


register_gym_envs()
