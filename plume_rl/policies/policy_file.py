"""The policy file format of trained policies: everything needed to rebuild a policy module, in one torch file.

A policy file (conventionally ``policy.pt``, inside a training run's folder) is a ``torch.save`` of a plain mapping:

==================  ===================================================================================
key                 value
==================  ===================================================================================
``format``          ``"plume-rl/policy"``
``version``         ``1``
``builder``         ``"package.module:function"``: a function returning the (untrained) policy module
``builder_kwargs``  the keyword arguments ``builder`` is called with (plain Python values)
``transforms``      keyword arguments of :func:`~plume_rl.transforms.standard_transforms` the policy expects
                    (e.g. ``{"history": 4}``)
``metadata``        free-form information (training recipe, seed, steps, ...), plain Python values
``state_dict``      the module's ``state_dict()``
==================  ===================================================================================

Only plain values and tensors are stored, so files load with ``torch.load(..., weights_only=True)``: loading a policy
file runs no pickled code, only the named builder.

A builder whose module has moved is looked up at its new home (``plume_rl.models:mlp_actor``, as files written
before the network factories moved to :mod:`plume_rl.modules` name it, loads ``plume_rl.modules:mlp_actor``).
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase

from plume_rl.files import atomic_write

__all__ = ["POLICY_FORMAT", "POLICY_VERSION", "PolicyFileError", "load_policy", "save_policy"]

#: The ``format`` entry of every policy file.
POLICY_FORMAT = "plume-rl/policy"
#: The version of the format this code writes and reads.
POLICY_VERSION = 1

_KEYS = ("format", "version", "builder", "builder_kwargs", "transforms", "metadata", "state_dict")
#: Modules of builders that have moved: the old module name → the new one (stored builder names stay loadable).
_MOVED_MODULES = {"plume_rl.models": "plume_rl.modules"}


class PolicyFileError(ValueError):
    """A policy file is unreadable, of the wrong format, or does not rebuild into its module."""


def _check_plain(value: Any, what: str, path: Path) -> None:
    try:
        json.dumps(value, allow_nan=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: {what} must hold plain values (numbers, strings, lists, dicts): {e}") from e


def _import_builder(builder: str, path: Path):
    """The function ``package.module:function`` names."""
    if not isinstance(builder, str) or builder.count(":") != 1 or not all(builder.split(":")):
        raise PolicyFileError(f"{path}: builder must look like 'package.module:function', got {builder!r}")
    module_name, func_name = builder.split(":")
    module_name = _MOVED_MODULES.get(module_name, module_name)
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise PolicyFileError(f"{path}: unknown builder {builder!r}: cannot import '{module_name}' ({e})") from e
    func = module
    for part in func_name.split("."):
        func = getattr(func, part, None)
        if func is None:
            raise PolicyFileError(f"{path}: unknown builder {builder!r}: '{module_name}' has no '{func_name}'")
    if not callable(func):
        raise PolicyFileError(f"{path}: builder {builder!r} is not callable")
    return func


def _build(builder: str, kwargs: dict[str, Any], path: Path) -> TensorDictModuleBase:
    func = _import_builder(builder, path)
    try:
        module = func(**kwargs)
    except Exception as e:  # noqa: BLE001 (any failure of user code is reported against the file)
        raise PolicyFileError(f"{path}: builder {builder!r} failed with builder_kwargs {kwargs}: {e}") from e
    if not isinstance(module, TensorDictModuleBase):
        raise PolicyFileError(f"{path}: builder {builder!r} returned {type(module).__name__}, not a TensorDict module")
    return module


def save_policy(
    path: str | os.PathLike,
    module: TensorDictModuleBase,
    *,
    builder: str,
    builder_kwargs: dict[str, Any],
    transforms: dict[str, Any],
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Writes a trained policy to a policy file, atomically; never overwrites.

    The builder is checked before anything is written: ``builder(**builder_kwargs)`` must rebuild a module whose
    state dict has the same keys and shapes as ``module``'s, so that :func:`load_policy` will succeed.

    Args:
        path: Destination file (must not exist; its folder is created).
        module: The trained policy (a TensorDict module reading the env tensordict and writing ``action``).
        builder: ``"package.module:function"``, a function returning an untrained module of the same architecture.
        builder_kwargs: Keyword arguments of ``builder`` (plain values).
        transforms: Keyword arguments of :func:`~plume_rl.transforms.standard_transforms` the policy runs with.
        metadata: Free-form information about the policy (plain values).

    Returns:
        The path written.

    Raises:
        FileExistsError: If ``path`` exists.
        PolicyFileError: If the builder cannot be imported or does not rebuild ``module``.
        ValueError: If ``builder_kwargs``, ``transforms`` or ``metadata`` hold values other than plain ones.
    """
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; refusing to overwrite it")
    metadata = {} if metadata is None else metadata
    for what, value in (("builder_kwargs", builder_kwargs), ("transforms", transforms), ("metadata", metadata)):
        if not isinstance(value, dict):
            raise ValueError(f"{path}: {what} must be a dict, got {type(value).__name__}")
        _check_plain(value, what, path)
    state = {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
    _check_state(_build(builder, builder_kwargs, path), state, path)
    data = {
        "format": POLICY_FORMAT,
        "version": POLICY_VERSION,
        "builder": builder,
        "builder_kwargs": dict(builder_kwargs),
        "transforms": dict(transforms),
        "metadata": dict(metadata),
        "state_dict": state,
    }
    return atomic_write(path, lambda f: torch.save(data, f), overwrite=False)


def _check_state(module: TensorDictModuleBase, state: dict[str, torch.Tensor], path: Path) -> None:
    """Raises unless ``state`` has exactly ``module``'s keys and shapes."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [k for k in own if k in state and tuple(own[k].shape) != tuple(state[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:5]}")
        if shapes:
            k = shapes[0]
            parts.append(f"'{k}' has shape {tuple(state[k].shape)}, the module expects {tuple(own[k].shape)}")
        raise PolicyFileError(f"{path}: state_dict does not match the builder's module: {'; '.join(parts)}")


def load_policy(path: str | os.PathLike) -> tuple[TensorDictModuleBase, dict[str, Any], dict[str, Any]]:
    """Rebuilds a policy from a policy file.

    Args:
        path: A file written by :func:`save_policy`.

    Returns:
        ``(module, transforms, metadata)``: the policy (on the CPU, in eval mode), the keyword arguments of
        :func:`~plume_rl.transforms.standard_transforms` it expects, and the file's metadata.

    Raises:
        FileNotFoundError: If the file does not exist.
        PolicyFileError: If it is not a torch file, not a plume-rl policy file, of an unsupported version, names a
            builder that cannot be imported, or holds a state dict that does not fit the rebuilt module.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy file not found: {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 (pickle, zip and torch errors alike mean "not a policy file")
        raise PolicyFileError(f"{path}: not a plume-rl policy file (torch.load failed: {e})") from e
    if not isinstance(data, dict) or data.get("format") != POLICY_FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise PolicyFileError(f"{path}: not a plume-rl policy file (format {found!r}, expected {POLICY_FORMAT!r})")
    if data.get("version") != POLICY_VERSION:
        raise PolicyFileError(
            f"{path}: unsupported policy file version {data.get('version')!r} (this plume-rl reads {POLICY_VERSION})"
        )
    missing = [k for k in _KEYS if k not in data]
    if missing:
        raise PolicyFileError(f"{path}: policy file lacks {missing}")
    for key in ("builder_kwargs", "transforms", "metadata", "state_dict"):
        if not isinstance(data[key], dict):
            raise PolicyFileError(f"{path}: '{key}' must be a mapping, got {type(data[key]).__name__}")
    module = _build(data["builder"], data["builder_kwargs"], path)
    _check_state(module, data["state_dict"], path)
    module.load_state_dict(data["state_dict"])
    module.eval()
    return module, dict(data["transforms"]), dict(data["metadata"])
