"""Policies by name or path: what ``plume-rl evaluate POLICY`` accepts.

A *policy spec* is a built-in name (:data:`POLICY_NAMES`) or the path of a trained policy: a policy file
(:mod:`plume_rl.policies.policy_file`), a training run's folder holding ``policy.pt``, or a Stable-Baselines3 model
file (``.zip``, :mod:`plume_rl.policies.sb3_policy`; needs the ``sb3`` extra). :func:`resolve_policy` turns a
spec into a :class:`PolicySpec`: the transforms the policy needs and a ``build(env)`` that makes the module for the
env it will run in. The optional model-based policies are imported lazily, so that one missing or broken module does
not take the others down.
"""

from __future__ import annotations

import copy
import importlib
import inspect
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from plume_rl.config import did_you_mean

if TYPE_CHECKING:  # annotations only: the registry's names load without torch
    from tensordict.nn import TensorDictModuleBase
    from torchrl.envs import EnvBase

__all__ = ["POLICY_FILE", "POLICY_NAMES", "PolicySpec", "resolve_policy"]

#: The built-in policies, by name: ``(module, class, constructor keyword arguments)``. ``env`` and ``seed`` in the
#: keyword arguments stand for the env the policy runs in and the evaluation seed.
_BUILTINS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "upflow": ("plume_rl.policies.baselines", "UpflowPolicy", {}),
    "random": ("plume_rl.policies.baselines", "RandomHeadingPolicy", {"seed": "seed"}),
    "surge-cast": ("plume_rl.policies.surge_cast", "SurgeCastPolicy", {"env": "env"}),
    "infotaxis": ("plume_rl.policies.infotaxis", "InfotaxisPolicy", {"env": "env"}),
    "dp": ("plume_rl.policies.dp_expert", "DPExpert", {"env": "env"}),
    "dp-oracle": ("plume_rl.policies.dp_expert", "DPExpert", {"env": "env", "oracle_flow": True}),
    # Algorithm 1 as printed (plume_rl.policies.dp_expert.PAPER_CONFIG; a test keeps the two in step)
    "dp-paper": (
        "plume_rl.policies.dp_expert",
        "DPExpert",
        {
            "env": "env",
            "update": "paper",
            "target": "alpha",
            "search_update": False,
            "epsilon_d": 0.5,
            "epsilon_nd": 0.05,
        },
    ),
}

#: Names :func:`resolve_policy` knows; anything else is taken as a path.
POLICY_NAMES: tuple[str, ...] = tuple(_BUILTINS)

#: The policy file inside a training run's folder.
POLICY_FILE = "policy.pt"


@dataclass(frozen=True)
class PolicySpec:
    """A resolved policy: what it needs and how to make it.

    Attributes:
        name: Short name, used in tables and folder names (the built-in name, or the run folder's / file's name).
        transforms: Keyword arguments of :func:`~plume_rl.transforms.standard_transforms` for the env the policy
            runs in (``{}`` for the built-ins, which read the raw keys the standard stack keeps).
        factory: ``factory(env)`` makes the module; use :meth:`build`.
        source: The policy file of a trained policy, ``None`` for a built-in.
        metadata: The policy file's metadata (``{}`` for a built-in).
    """

    name: str
    transforms: dict[str, Any]
    factory: Callable[[EnvBase], TensorDictModuleBase] = field(repr=False)
    source: Path | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def build(self, env: EnvBase) -> TensorDictModuleBase:
        """A fresh policy module for ``env`` (the transformed env it will run in), on the env's device."""
        module = self.factory(env)
        return module.to(env.device)


def _builtin(name: str, seed: int) -> PolicySpec:
    module_name, cls_name, kwargs = _BUILTINS[name]
    try:
        cls = getattr(importlib.import_module(module_name), cls_name)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"policy '{name}' is not available: cannot import {module_name}.{cls_name} ({e})") from e

    def factory(env: EnvBase) -> TensorDictModuleBase:
        values = {"env": env, "seed": seed}
        args = {k: values[v] if isinstance(v, str) and v in values else v for k, v in kwargs.items()}
        return cls(**args)

    return PolicySpec(name=name, transforms={}, factory=factory)


def _check_transforms(transforms: dict[str, Any], path: Path) -> None:
    from plume_rl.transforms import standard_transforms

    params = inspect.signature(standard_transforms).parameters
    valid = sorted(k for k, p in params.items() if p.kind is inspect.Parameter.KEYWORD_ONLY)
    bad = sorted(set(transforms) - set(valid))
    if bad:
        raise ValueError(f"{path}: unknown transforms key '{bad[0]}'; valid keys are {valid}")


def _trained(path: Path) -> PolicySpec:
    from plume_rl.policies.policy_file import load_policy

    file = path / POLICY_FILE if path.is_dir() else path
    if not file.is_file():
        raise FileNotFoundError(f"policy run folder {path} has no {POLICY_FILE}")
    module, transforms, metadata = load_policy(file)
    _check_transforms(transforms, file)
    name = file.parent.name if file.stem == "policy" and file.parent.name else file.stem
    name = name or "policy"

    def factory(env: EnvBase) -> TensorDictModuleBase:
        return copy.deepcopy(module)

    return PolicySpec(name=name, transforms=transforms, factory=factory, source=file, metadata=metadata)


def _sb3(path: Path) -> PolicySpec:
    from plume_rl.policies.sb3_policy import load_sb3_policy

    module = load_sb3_policy(path)

    def factory(env: EnvBase) -> TensorDictModuleBase:
        return copy.deepcopy(module)

    meta = {"format": "stable-baselines3", "observation": "features" if module.features else "raw"}
    return PolicySpec(name=path.stem, transforms={}, factory=factory, source=path, metadata=meta)


def resolve_policy(spec: str | os.PathLike, *, seed: int = 0) -> PolicySpec:
    """Resolves a policy name or path.

    Args:
        spec: One of :data:`POLICY_NAMES` (``upflow``, ``random``, ``surge-cast``, ``infotaxis``, ``dp``,
            ``dp-oracle``), a policy file, or a training run folder holding ``policy.pt``.
        seed: Seed of the policy's own randomness (``random``'s generator).

    Returns:
        The resolved policy. A policy file is loaded and checked here, so that a bad file fails before any
        episode runs.

    Raises:
        FileNotFoundError: If ``spec`` is not a name and looks like a path that does not exist (the message lists
            the valid names).
        ValueError: If ``spec`` is neither a name nor a path, or a built-in policy's module cannot be imported.
        PolicyFileError: If the policy file is invalid (a ``ValueError``).
    """
    text = os.fspath(spec)
    if text in _BUILTINS:
        return _builtin(text, seed)
    path = Path(text)
    if path.is_file() and path.suffix == ".zip":
        return _sb3(path)
    if path.exists():
        return _trained(path)
    names = ", ".join(POLICY_NAMES)
    if os.sep in text or "/" in text or path.suffix in (".pt", ".pth", ".zip"):
        raise FileNotFoundError(
            f"policy '{text}': no such file or folder (give a policy file, a run folder with {POLICY_FILE}, "
            f"a Stable-Baselines3 model .zip, or one of: {names})"
        )
    raise ValueError(f"unknown policy '{text}'{did_you_mean(text, POLICY_NAMES)}: not a path, and not one of: {names}")
