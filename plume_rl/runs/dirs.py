"""Run folders and their resolved configs.

A training run lives in one folder (:func:`create_run_dir`, by default ``runs/train/<name>``, suffixed ``-1``,
``-2``, ... if taken)::

    config.yaml          the resolved config (save_config / load_config)
    checkpoints/         plume_rl.runs.checkpoint.Checkpointer
    metrics.csv          plume_rl.runs.logs.MetricLogger.log
    episodes.csv         plume_rl.runs.logs.MetricLogger.log_episodes, read by plume_rl.runs.logs.read_training_log
    tb/                  TensorBoard events
    run.lock             held by the training that writes there (hold_run_dir)

A ``config.yaml`` is never replaced: saving the same config again (on resume) is a no-op, saving another is an error.
"""

from __future__ import annotations

import os
import socket
import time
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

try:
    import fcntl
except ImportError:  # Windows: no advisory locks through fcntl; hold_run_dir then holds nothing
    fcntl = None  # type: ignore[assignment]

import yaml

from plume_rl.config import ConfigError, to_jsonable
from plume_rl.files import atomic_write_text, safe_name

__all__ = [
    "CONFIG_FILE",
    "LOCK_FILE",
    "RunDirBusy",
    "create_run_dir",
    "hold_run_dir",
    "load_config",
    "open_run_dir",
    "save_config",
]

#: The resolved config of a run, in its folder.
CONFIG_FILE = "config.yaml"
#: The lock a training holds on its run folder while it writes there (:func:`hold_run_dir`).
LOCK_FILE = "run.lock"


class RunDirBusy(ValueError):
    """A run folder is held by another training (a second writer would mix its files with the first's).

    A ValueError, like the package's other refusals of what it was given, so that the CLI reports it in one line.
    """


def create_run_dir(name: str, root: str | os.PathLike = "runs/train") -> Path:
    """Creates a new, empty run folder ``root/<name>``, or ``root/<name>-1``, ``-2``, ... if taken.

    Creation is race-safe: each candidate is created with ``mkdir(exist_ok=False)``, so two processes never get the
    same folder.

    Args:
        name: Run name (characters other than letters, digits, ``.``, ``_`` and ``-`` become ``_``).
        root: Parent folder (created if needed).

    Returns:
        The folder created.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    base = safe_name(name)
    i = 0
    while True:
        cand = root / (base if i == 0 else f"{base}-{i}")
        try:
            cand.mkdir(exist_ok=False)
        except FileExistsError:
            i += 1
            continue
        return cand


def open_run_dir(path: str | os.PathLike) -> Path:
    """An existing run folder, for resuming.

    Args:
        path: The run folder.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        FileNotFoundError: If ``path`` is not a folder or holds no ``config.yaml`` (it is not a run).
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"run folder not found: {path}")
    if not (path / CONFIG_FILE).is_file():
        raise FileNotFoundError(f"{path} is not a training run: it has no {CONFIG_FILE}")
    return path


@contextmanager
def hold_run_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Holds the run folder ``path`` for one training: a second training of the same folder is refused meanwhile.

    The lock is the kernel's (``flock`` on ``path/run.lock``), so it goes with the process however that ends, even
    killed with SIGKILL: a later resume never finds a stale lock. It guards against two writers of one folder, such
    as ``plume-rl train --resume DIR`` started twice, or a sweep resumed while a trial of the killed one still runs.
    ``run.lock`` holds a note of its holder (host, process id, start time), which the refusal quotes; it is the one
    file plume-rl writes in place, since a lock must stay the same file. Where ``fcntl`` is missing (Windows) it
    holds nothing, and on a filesystem without locks it warns and holds nothing.

    Args:
        path: The run folder (it must exist).

    Yields:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        RunDirBusy: If another process holds the folder; nothing in it has changed.
    """
    path = Path(path)
    if fcntl is None:
        yield path
        return
    lock = path / LOCK_FILE
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        held = True
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = lock.read_text(encoding="utf-8", errors="replace").strip() or "another process"
            raise RunDirBusy(
                f"{path} is held by another training ({holder}); wait for it to end, or stop it, then try again"
            ) from None
        except OSError as e:  # a filesystem without locks (some network mounts): train on, unguarded, and say so
            warnings.warn(f"{lock}: this filesystem gives no lock ({e}); the run folder is not held", stacklevel=3)
            held = False
        if held:
            note = f"host {socket.gethostname()}, pid {os.getpid()}, since {time.strftime('%Y-%m-%d %H:%M:%S')}"
            os.ftruncate(fd, 0)
            os.pwrite(fd, note.encode() + b"\n", 0)
        yield path
    finally:
        os.close(fd)  # closing the last descriptor releases the lock


def _first_difference(a: Any, b: Any, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            if k not in a or k not in b or a[k] != b[k]:
                where = f"{prefix}.{k}" if prefix else str(k)
                if k in a and k in b:
                    return _first_difference(a[k], b[k], where)
                return where
    return prefix or "<root>"


def save_config(run_dir: str | os.PathLike, config: Mapping[str, Any] | Any) -> Path:
    """Writes a run's resolved config to ``run_dir/config.yaml`` (atomically).

    An existing ``config.yaml`` is never replaced: saving the same config again (e.g. on resume) is a no-op, saving
    a different one is an error.

    Args:
        run_dir: The run folder.
        config: The resolved config: a mapping or a (nested) dataclass of plain values.

    Returns:
        The path of ``config.yaml``.

    Raises:
        ConfigError: If the config holds values YAML cannot represent, or ``config.yaml`` exists with a different
            config (the message names the file and the first differing key).
    """
    path = Path(run_dir) / CONFIG_FILE
    data = to_jsonable(config)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping, got {type(config).__name__}")
    try:
        text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: config holds a value YAML cannot represent: {e}") from e
    normalized = yaml.safe_load(text)
    if path.exists():
        existing = load_config(run_dir)
        if existing != normalized:
            key = _first_difference(existing, normalized)
            raise ConfigError(f"{path} exists with a different config (first difference at '{key}'); not overwriting")
        return path
    return atomic_write_text(path, text)


def load_config(run_dir: str | os.PathLike) -> dict[str, Any]:
    """Reads a run's ``config.yaml``.

    Args:
        run_dir: The run folder.

    Returns:
        The config as a plain mapping.

    Raises:
        FileNotFoundError: If there is no ``config.yaml``.
        ConfigError: If it is not valid YAML or not a mapping.
    """
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data
