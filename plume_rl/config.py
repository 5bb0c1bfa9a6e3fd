"""Typed loading of YAML files into dataclasses, with errors that name the key and the file.

A schema is a (nested) frozen dataclass whose fields are annotated with ``bool``, ``int``, ``float``, ``str``,
``tuple[float, float]``-style tuples, ``Literal[...]``, ``X | None``, ``dict[str, Any]`` (a free-form mapping, passed
through) or another dataclass. Unknown keys, wrong types
and missing required keys are errors; ints are accepted where floats are expected (``1`` for ``1.0``), and strings
that YAML 1.1 leaves unparsed such as ``1e-4`` are accepted as floats.

:func:`load_config` is the one loader of such files (scenarios, recipes): a built-in name or a path, ``base_dir``
set to the file's folder, overrides merged in, the schema checked. Schemas check their values with :func:`check`.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import numpy as np
import yaml

__all__ = [
    "ConfigError",
    "RangeError",
    "available_configs",
    "check",
    "did_you_mean",
    "find_config",
    "from_dict",
    "load_config",
    "load_yaml",
    "merge",
    "parse_overrides",
    "to_dict",
    "to_jsonable",
]

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is missing, unknown or of the wrong type."""

    @classmethod
    def at(cls, key: str, source: str | None, message: str) -> ConfigError:
        """The error for ``key`` (dotted) in ``source`` (a file, possibly with overrides): ``'key' in source: ...``."""
        return cls(f"{_where(key, source)}: {message}")


class RangeError(ValueError):
    """A value outside its allowed range or choices, raised by :func:`check`; ``key`` is the name it checked."""

    def __init__(self, message: str, key: str) -> None:
        super().__init__(message)
        self.key = key


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices`` to a mistyped ``word``, or ``""`` if none is close."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _where(path: str, source: str | None) -> str:
    return f"'{path}'" + (f" in {source}" if source else "")


def _bound(x: float) -> str:
    """A bound as written in messages: large powers of two as ``2**k`` (the seed ranges)."""
    if isinstance(x, int) and x >= 1 << 10 and not x & (x - 1):
        return f"2**{x.bit_length() - 1}"
    return str(x)


def check(
    name: str,
    value: Any,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    one_of: Sequence[Any] | None = None,
    integer: bool = False,
    note: str = "",
) -> None:
    """Checks a value against bounds or a set of choices: the one check of the config schemas' ``__post_init__``.

    The message reads ``name must be > 0, got -1``, ``name must be in (0, 1], got 1.5`` (both bounds) or
    ``name must be 'a' or 'b', got 'c'``; :func:`from_dict` adds the section and the file.

    Args:
        name: The key, as the message names it (``lr_actor``, ``sensor.threshold``).
        value: The value.
        gt: Exclusive lower bound.
        ge: Inclusive lower bound.
        lt: Exclusive upper bound.
        le: Inclusive upper bound.
        one_of: The allowed values.
        integer: ``value`` must also be an ``int`` (not a ``bool``): ``name must be an integer >= 1, got 2.5``.
        note: A reason added after the rule, e.g. ``(evaluation seeds lie above)``.

    Raises:
        RangeError: If ``value`` breaks a bound or is not one of ``one_of`` (a ``ValueError`` that knows ``name``,
            so that :func:`from_dict` names the dotted key).
    """
    suffix = f" {note}" if note else ""
    if one_of is not None:
        if value not in one_of:
            raise RangeError(f"{name} must be {' or '.join(map(repr, one_of))}{suffix}, got {value!r}", name)
        return
    low = (gt, "(", ">") if gt is not None else (ge, "[", ">=") if ge is not None else None
    high = (lt, ")", "<") if lt is not None else (le, "]", "<=") if le is not None else None
    if low and high:
        rule = f"in {low[1]}{_bound(low[0])}, {_bound(high[0])}{high[1]}"
    elif low or high:
        bound, _, op = low or high  # type: ignore[misc]
        rule = f"{op} {_bound(bound)}"
    else:
        rule = ""
    if integer and (isinstance(value, bool) or not isinstance(value, int)):
        raise RangeError(f"{name} must be an integer{' ' + rule if rule else ''}{suffix}, got {value!r}", name)
    ok = (
        (gt is None or value > gt)
        and (ge is None or value >= ge)
        and (lt is None or value < lt)
        and (le is None or value <= le)
    )
    if ok:
        return
    what = "an integer " if integer else ""
    raise RangeError(f"{name} must be {what}{rule}{suffix}, got {value}", name)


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
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{_where(path, source)}: expected a number, got {value!r}")
        if not math.isfinite(value):  # YAML's .inf / .nan: every float setting is a finite physical quantity
            raise ConfigError(f"{_where(path, source)}: expected a finite number, got {value!r}")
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
        hint = did_you_mean(unknown[0], fields)
        raise ConfigError(f"{_where(key, source)}: unknown key{hint}; valid keys here are {sorted(fields)}")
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
        if isinstance(e, RangeError) and e.key.split(".")[0].split("[")[0] in fields:  # one of this section's keys
            raise ConfigError(f"{_where(f'{prefix}.{e.key}' if prefix else e.key, source)}: {e}") from e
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


def to_jsonable(value: Any, *, finite: bool = False, default: Callable[[Any], Any] | None = None) -> Any:
    """Nested dataclasses, mappings and sequences as plain dicts and lists, for ``json.dumps`` or ``yaml.safe_dump``.

    Dataclasses become dicts (:func:`to_dict`), mapping keys strings, tuples lists, paths strings and numpy scalars
    Python numbers.

    Args:
        value: The value.
        finite: Write NaN and infinities as ``None`` (strict JSON).
        default: Applied to any other value (e.g. ``str``); ``None`` leaves it as it is, for the writer to reject.

    Returns:
        The plain value.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_jsonable(to_dict(value), finite=finite, default=default)
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v, finite=finite, default=default) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [to_jsonable(v, finite=finite, default=default) for v in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and finite and not math.isfinite(value):
        return None
    if value is None or isinstance(value, bool | int | float | str) or default is None:
        return value
    return default(value)


def available_configs(search_dir: str | os.PathLike) -> list[str]:
    """Names of the built-in configs in a folder: the stems of its ``*.yaml`` files, sorted."""
    return sorted(p.stem for p in Path(search_dir).glob("*.yaml"))


def find_config(name_or_path: str | os.PathLike, search_dir: str | os.PathLike, *, what: str) -> Path:
    """The file of a config given by built-in name (``search_dir/<name>.yaml``) or by a ``.yaml`` / ``.yml`` path.

    Args:
        name_or_path: The name or path.
        search_dir: The folder of the built-ins.
        what: What the config is, as errors name it (``scenario``, ``recipe``).

    Returns:
        The path (a path is returned as given; :func:`load_yaml` checks that it exists).

    Raises:
        FileNotFoundError: If a name is not a built-in.
    """
    text = str(name_or_path)
    path = Path(text)
    if path.suffix not in (".yaml", ".yml"):
        path = Path(search_dir) / f"{text}.yaml"
        if not path.is_file():
            names = available_configs(search_dir)
            raise FileNotFoundError(
                f"unknown {what} '{text}'{did_you_mean(text, names)}: not a built-in ({', '.join(names)}) "
                f"and not a .yaml path"
            )
    return path


def load_config(
    schema: type[T],
    config: str | os.PathLike | T | Mapping[str, Any],
    *,
    search_dir: str | os.PathLike,
    what: str,
    overrides: Mapping[str, Any] | Sequence[str] = (),
    check_data: Callable[[dict[str, Any], str], None] | None = None,
    source: str | None = None,
) -> tuple[T, str]:
    """Loads a config file into its schema: the one loader of scenarios and recipes.

    The schema has a ``base_dir: str`` field, which the loader sets to the file's folder (relative paths in the file
    are taken from there); a file may not set it.

    Args:
        schema: The dataclass schema.
        config: A built-in name (a file in ``search_dir``), a path to a ``.yaml`` / ``.yml`` file, an instance of
            ``schema`` (checked again with the overrides; it keeps its ``base_dir``), or data already read (a run's
            saved config: it keeps the ``base_dir`` it holds, ``"."`` if none).
        search_dir: The folder of the built-ins.
        what: What the config is, as errors name it (``scenario``, ``recipe``).
        overrides: Values merged over the file's (:func:`merge`): a nested mapping, named in errors by its keys, or
            ``KEY=VALUE`` items (:func:`parse_overrides`), named by the items.
        check_data: Called with the merged data and its source before the schema is built (checks the schema
            cannot express).
        source: How errors name data given as a mapping (default ``"<mapping>"``).

    Returns:
        The config and its source, as errors name it: the file, plus the overrides if any.

    Raises:
        FileNotFoundError: If the name or path does not exist.
        ConfigError: On invalid YAML, an unknown key, a wrong type or an impossible value; the message names the key
            and the source.
    """
    if isinstance(config, schema):
        data, source, base = to_dict(config), "overrides", config.base_dir  # type: ignore[attr-defined]
    elif isinstance(config, Mapping):
        data = dict(config)
        source, base = source or "<mapping>", str(data.pop("base_dir", "."))
    else:
        path = find_config(config, search_dir, what=what)  # type: ignore[arg-type]
        data, source, base = load_yaml(path), str(path), str(path.resolve().parent)
        if "base_dir" in data:
            raise ConfigError.at(
                "base_dir", source, "unknown key (it is set by the loader; a run's config.yaml: give its run folder)"
            )
    if overrides:
        if isinstance(overrides, Mapping):
            extra, named = dict(overrides), sorted(overrides)
        else:
            extra, named = parse_overrides(overrides), list(overrides)
        data = merge(data, extra)
        source = f"{source} (with overrides {named})"
    data["base_dir"] = base
    if check_data is not None:
        check_data(data, source)
    return from_dict(schema, data, source=source), source
