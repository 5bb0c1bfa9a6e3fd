"""Typed loading of YAML files into dataclasses, with errors that name the key and the file.

A schema is a (nested) frozen dataclass whose fields are annotated with ``bool``, ``int``, ``float``, ``str``,
``tuple[float, float]``-style tuples, ``Literal[...]``, ``X | None``, ``dict[str, Any]`` (a free-form mapping, passed
through) or another dataclass. Unknown keys, wrong types
and missing required keys are errors; ints are accepted where floats are expected (``1`` for ``1.0``), and strings
that YAML 1.1 leaves unparsed such as ``1e-4`` are accepted as floats.
"""

from __future__ import annotations

import dataclasses
import os
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml

__all__ = ["ConfigError", "from_dict", "load_yaml", "merge", "parse_overrides", "to_dict"]

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown or of the wrong type."""


def _where(path: str, source: str | None) -> str:
    return f"'{path}'" + (f" in {source}" if source else "")


def _coerce(value: Any, tp: Any, path: str, source: str | None) -> Any:  # noqa: C901 (one branch per type)
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{_where(path, source)}: expected a mapping, got {value!r}")
        return from_dict(tp, value, source=source, prefix=path)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, path, source)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{_where(path, source)}: {value!r} matches none of {tp}")
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{_where(path, source)}: expected one of {list(get_args(tp))}, got {value!r}")
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{_where(path, source)}: expected a list of {len(args)}, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{path}[{i}]", source) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{_where(path, source)}: expected a list of {len(args)}, got {value!r}")
        return tuple(_coerce(v, a, f"{path}[{i}]", source) for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if tp is dict or origin is dict:  # a free-form mapping (e.g. scenario overrides), checked by whoever reads it
        if not isinstance(value, dict):
            raise ConfigError(f"{_where(path, source)}: expected a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{_where(path, source)}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{_where(path, source)}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{_where(path, source)}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{_where(path, source)}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported schema type {tp!r} at {path}")  # a bug in the schema, not in the file


def from_dict(cls: type[T], data: dict[str, Any], *, source: str | None = None, prefix: str = "") -> T:
    """Builds a dataclass from a mapping, checking every key and type.

    Args:
        cls: The dataclass schema.
        data: The values, possibly nested.
        source: The file the values came from, named in errors.
        prefix: Dotted path of ``data`` within the whole file, named in errors.

    Returns:
        The dataclass instance.

    Raises:
        ConfigError: On an unknown key, a missing required key, a wrong type, or a value the dataclass rejects.
    """
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ConfigError(f"{_where(key, source)}: unknown key; valid keys here are {sorted(fields)}")
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _coerce(value, hints[name], key, source)
    for name, f in fields.items():
        if name not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            key = f"{prefix}.{name}" if prefix else name
            raise ConfigError(f"{_where(key, source)}: required key is missing")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as e:
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(f"{_where(prefix or cls.__name__, source)}: {e}") from e


def merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Recursively merges ``override`` into a copy of ``base`` (mappings merge, other values replace)."""
    out = dict(base)
    for k, v in override.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def to_dict(obj: Any) -> Any:
    """A dataclass as plain nested dicts and lists (tuples become lists), ready for ``yaml.safe_dump``."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


def load_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """Reads a YAML mapping, with errors that name the file.

    Raises:
        FileNotFoundError: If the file does not exist.
        ConfigError: If it is not valid YAML or not a mapping.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from e
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def parse_overrides(items: list[str] | tuple[str, ...], *, what: str = "override") -> dict[str, Any]:
    """``KEY=VALUE`` items (dotted keys, YAML values) as a nested mapping, e.g. ``optim.lr_actor=3e-4``.

    Args:
        items: The items, e.g. from the command line.
        what: How errors name an item (e.g. ``--set``).

    Raises:
        ConfigError: On an item without ``=``, an empty key part, a key set both as a value and as a section, or a
            value that is not valid YAML.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        parts = key.strip().split(".")
        if not sep or any(not p for p in parts):
            raise ConfigError(f"{what} {item!r}: expected KEY=VALUE, e.g. max_steps=200 or flow.speed=0.5")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"{what} {item!r}: the value is not valid YAML ({e})") from e
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{what} {item!r}: '{p}' is set both as a value and as a section")
        if isinstance(node.get(parts[-1]), dict):
            raise ConfigError(f"{what} {item!r}: '{parts[-1]}' is set both as a value and as a section")
        node[parts[-1]] = value
    return out
