"""Training-run infrastructure: run folders, configs, checkpoints, replay buffers, metric logs, progress, plots.

A training run lives in one folder (:func:`create_run_dir`, by default ``runs/train/<name>``, suffixed ``-1``,
``-2``, ... if taken)::

    config.yaml          the resolved config (save_config / load_config)
    checkpoints/
        step-<N>.pt      torch.save of the state captured at env step N (Checkpointer)
        step-<N>.replay/ replay buffers saved with that checkpoint (only the last one's are kept)
        last             JSON pointer {"step": N, "file": "step-N.pt"} to the newest complete checkpoint
    metrics.csv          long format: step, key, value (MetricLogger.log)
    episodes.csv         one row per finished training episode: episode, outcome, steps, reward, ...
                         (MetricLogger.log_episodes; read by plume_rl.evaluation.read_training_log)
    tb/                  TensorBoard events

**Nothing is lost or silently overwritten.** Files are written to a temporary file in the same folder, flushed to
disk and renamed over their destination (``os.replace``), so a crash leaves either the old or the new version, never
a partial one; the ``last`` pointer is updated only after its checkpoint is complete. Logs are appended to, never
truncated, when a run resumes; :meth:`MetricLogger.truncate_after` drops the rows written after the checkpoint a run
resumes from (so a crash between a checkpoint and later log lines does not duplicate them).

**Resuming.** :meth:`Checkpointer.capture` gathers the ``state_dict()`` of modules, optimisers and target networks,
plain counters and the state of every random number generator (Python ``random``, NumPy's global generator, torch's
CPU (and CUDA, if initialised) generators and any given ``torch.Generator``); :meth:`Checkpointer.restore` puts them
back, so that a resumed run draws the same random numbers as an uninterrupted one.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import random
import re
import shutil
import sys
import tempfile
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from plume_rl.config import ConfigError, to_dict
from plume_rl.files import default_file_mode, safe_name

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "METRIC_NAMESPACES",
    "Checkpointer",
    "MetricLogger",
    "ProgressBar",
    "create_run_dir",
    "finished_episodes",
    "load_config",
    "load_replay_buffer",
    "open_run_dir",
    "plot_learning_curve",
    "rng_state",
    "save_config",
    "save_replay_buffer",
    "set_rng_state",
]

#: The ``format`` entry of every state captured by :meth:`Checkpointer.capture`.
CHECKPOINT_FORMAT = "plume-rl/checkpoint"
#: The version of the checkpoint layout this code writes and reads.
CHECKPOINT_VERSION = 1
#: The namespaces a metric key may start with.
METRIC_NAMESPACES = ("train/", "eval/", "time/", "pretrain/")

_CONFIG = "config.yaml"
_OUTCOMES = ("found", "lost", "out", "timeout")  # plume_rl.envs.plume_tracing.OUTCOMES[1:]
_EPISODE_COLUMNS = ("episode", "outcome", "steps", "reward")
_METRIC_COLUMNS = ("step", "key", "value")
_KEY_RE = re.compile(r"[A-Za-z0-9_./-]+")
_REPLAY_MARKER = "plume_rl_replay.json"


# ------------------------------------------------------------------------------------------------- atomic writes
def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: Path, write, mode: str = "wb") -> Path:
    """Writes ``path`` atomically: ``write(f)`` into a temporary sibling, fsync, ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"newline": "", "encoding": "utf-8"})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def _atomic_write_text(path: Path, text: str) -> Path:
    return _atomic_write(path, lambda f: f.write(text), mode="w")


# ----------------------------------------------------------------------------------------------------- run folders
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
    if not (path / _CONFIG).is_file():
        raise FileNotFoundError(f"{path} is not a training run: it has no {_CONFIG}")
    return path


def _plain(value: Any) -> Any:
    """Nested dataclasses, mappings and sequences as plain dicts and lists, ready for ``yaml.safe_dump``."""
    if is_dataclass(value) and not isinstance(value, type):
        return _plain(to_dict(value))
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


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
    path = Path(run_dir) / _CONFIG
    data = _plain(config)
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
    return _atomic_write_text(path, text)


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
    path = Path(run_dir) / _CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


# ------------------------------------------------------------------------------------------------------------ RNGs
def rng_state(generators: Mapping[str, torch.Generator] | None = None) -> dict[str, Any]:
    """The state of every random number generator a training run draws from.

    Args:
        generators: Extra ``torch.Generator`` objects by name (e.g. a policy's exploration generator).

    Returns:
        A mapping of plain values and tensors (loadable with ``torch.load(..., weights_only=True)``): Python
        ``random``, NumPy's global generator, torch's CPU generator, torch's CUDA generators (if CUDA is
        initialised) and ``generators``.
    """
    version, internal, gauss = random.getstate()
    np_state = np.random.get_state(legacy=False)
    state: dict[str, Any] = {
        "python": {"version": version, "internal": list(internal), "gauss": gauss},
        "numpy": {
            "bit_generator": np_state["bit_generator"],
            "key": torch.from_numpy(np.asarray(np_state["state"]["key"], dtype=np.int64).copy()),
            "pos": int(np_state["state"]["pos"]),
            "has_gauss": int(np_state["has_gauss"]),
            "gauss": float(np_state["gauss"]),
        },
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() and torch.cuda.is_initialized() else [],
        "generators": {name: g.get_state() for name, g in (generators or {}).items()},
    }
    return state


def set_rng_state(state: Mapping[str, Any], generators: Mapping[str, torch.Generator] | None = None) -> None:
    """Restores the generators captured by :func:`rng_state`.

    Args:
        state: A mapping returned by :func:`rng_state`.
        generators: The ``torch.Generator`` objects to restore, by the names they were captured under.

    Raises:
        KeyError: If a generator in ``generators`` was not captured (the message names it).
    """
    py = state["python"]
    random.setstate((py["version"], tuple(py["internal"]), py["gauss"]))
    npst = state["numpy"]
    np.random.set_state(
        {
            "bit_generator": npst["bit_generator"],
            "state": {"key": np.asarray(npst["key"], dtype=np.uint32), "pos": int(npst["pos"])},
            "has_gauss": int(npst["has_gauss"]),
            "gauss": float(npst["gauss"]),
        }
    )
    torch.set_rng_state(state["torch"])
    cuda = state.get("cuda") or []
    if cuda and torch.cuda.is_available() and torch.cuda.device_count() == len(cuda):
        torch.cuda.set_rng_state_all(cuda)
    saved = state.get("generators", {})
    for name, g in (generators or {}).items():
        if name not in saved:
            raise KeyError(f"generator {name!r} is not in the saved RNG state (saved: {sorted(saved)})")
        g.set_state(saved[name])


# ----------------------------------------------------------------------------------------------------- replay buffers
def save_replay_buffer(rb: Any, path: str | os.PathLike) -> Path:
    """Saves a torchrl replay buffer to the folder ``path`` with ``rb.dumps``, atomically.

    The buffer is dumped into a temporary sibling folder that then replaces ``path``; a folder already at ``path``
    must be one this function wrote (it holds ``plume_rl_replay.json``). Storage contents, the writer's cursor and
    the sampler's state are saved; sampling draws from torch's global generator, which :func:`rng_state` captures.

    Args:
        rb: A ``torchrl.data.ReplayBuffer`` (e.g. a ``TensorDictReplayBuffer`` with a ``LazyTensorStorage`` or
            ``LazyMemmapStorage`` and a random or slice sampler).
        path: The destination folder.

    Returns:
        ``path``.

    Raises:
        FileExistsError: If ``path`` exists and is not a replay buffer saved by this function.
    """
    path = Path(path)
    if path.exists() and not (path / _REPLAY_MARKER).is_file():
        raise FileExistsError(f"{path} exists and is not a saved replay buffer; refusing to overwrite it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp = path.parent / f".{path.name}.tmp-{tag}"
    old = path.parent / f".{path.name}.old-{tag}"
    tmp.mkdir()
    try:
        n = len(rb)
        if n:  # torchrl cannot dump an empty (uninitialised) storage
            rb.dumps(tmp / "buffer")
        _atomic_write_text(tmp / _REPLAY_MARKER, json.dumps({"len": n, "type": type(rb).__name__}) + "\n")
        _fsync_dir(tmp)
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old.exists() and not path.exists():
            os.replace(old, path)
        raise
    _fsync_dir(path.parent)
    shutil.rmtree(old, ignore_errors=True)
    return path


def load_replay_buffer(rb: Any, path: str | os.PathLike) -> Any:
    """Loads a replay buffer saved by :func:`save_replay_buffer` into ``rb`` (built like the one saved).

    Args:
        rb: An empty replay buffer with the same storage, writer and sampler types as the one saved.
        path: The folder written by :func:`save_replay_buffer`.

    Returns:
        ``rb``.

    Raises:
        FileNotFoundError: If ``path`` is not a saved replay buffer.
        ValueError: If the loaded buffer does not hold as many items as were saved.
    """
    path = Path(path)
    if not (path / _REPLAY_MARKER).is_file():  # a crash between the two renames of a save leaves the old copy aside
        aside = sorted(path.parent.glob(f".{path.name}.old-*")) if path.parent.is_dir() else []
        aside = [p for p in aside if (p / _REPLAY_MARKER).is_file()]
        if path.exists() or not aside:
            raise FileNotFoundError(f"no saved replay buffer at {path}")
        path = aside[-1]
    marker = path / _REPLAY_MARKER
    meta = json.loads(marker.read_text())
    if meta["len"]:
        rb.loads(path / "buffer")
    if len(rb) != meta["len"]:
        raise ValueError(f"{path}: loaded {len(rb)} items, {meta['len']} were saved (was the buffer empty?)")
    return rb


# ------------------------------------------------------------------------------------------------------ checkpoints
_STEP_RE = re.compile(r"step-(\d+)\.pt")


class Checkpointer:
    """Writes and reads a run's checkpoints in ``run_dir/checkpoints``.

    Each :meth:`save` writes ``step-<N>.pt`` atomically, then (atomically) points ``last`` at it, then prunes old
    checkpoints beyond the newest ``keep`` (the one ``last`` points to is never removed). Replay buffers saved with a
    checkpoint go to ``step-<N>.replay/<name>``; only the newest checkpoint's are kept (they are large).

    Args:
        run_dir: The run folder.
        keep: How many checkpoints to keep (at least 1).
    """

    def __init__(self, run_dir: str | os.PathLike, keep: int = 3) -> None:
        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
            raise ValueError(f"keep must be an integer >= 1, got {keep!r}")
        self.run_dir = Path(run_dir)
        self.dir = self.run_dir / "checkpoints"
        self.keep = keep

    # --------------------------------------------------------------------------------------------- capture/restore
    @staticmethod
    def capture(
        modules: Mapping[str, Any],
        counters: Mapping[str, Any] | None = None,
        generators: Mapping[str, torch.Generator] | None = None,
    ) -> dict[str, Any]:
        """The state to checkpoint.

        Args:
            modules: Objects with ``state_dict()`` by name: modules, optimisers, target networks, schedulers, ...
            counters: Plain values (env steps, episodes, updates, ...).
            generators: ``torch.Generator`` objects by name (global generators are always captured).

        Returns:
            A mapping of plain values and tensors for :meth:`save` and :meth:`restore`.
        """
        for name, obj in modules.items():
            if not callable(getattr(obj, "state_dict", None)):
                raise TypeError(f"module {name!r} ({type(obj).__name__}) has no state_dict()")
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "modules": {name: obj.state_dict() for name, obj in modules.items()},
            "counters": dict(counters or {}),
            "rng": rng_state(generators),
        }

    @staticmethod
    def restore(
        state: Mapping[str, Any],
        modules: Mapping[str, Any],
        generators: Mapping[str, torch.Generator] | None = None,
    ) -> dict[str, Any]:
        """Puts a captured state back.

        Args:
            state: A mapping from :meth:`capture` (or :meth:`load_last`).
            modules: The objects to load, by the names they were captured under (each must have been captured).
            generators: The ``torch.Generator`` objects to restore, by name.

        Returns:
            The counters.

        Raises:
            ValueError: If ``state`` is not a plume-rl checkpoint of this version.
            KeyError: If a module or generator was not captured (the message names it).
        """
        if state.get("format") != CHECKPOINT_FORMAT or state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(
                f"not a plume-rl checkpoint of version {CHECKPOINT_VERSION} "
                f"(format {state.get('format')!r}, version {state.get('version')!r})"
            )
        saved = state["modules"]
        missing = [name for name in modules if name not in saved]
        if missing:
            raise KeyError(f"checkpoint holds no state for {missing} (it holds {sorted(saved)})")
        for name, obj in modules.items():
            obj.load_state_dict(saved[name])
        set_rng_state(state["rng"], generators)
        return dict(state["counters"])

    # ------------------------------------------------------------------------------------------------- save/load
    def path(self, step: int) -> Path:
        """The checkpoint file of env step ``step``."""
        return self.dir / f"step-{step}.pt"

    def steps(self) -> list[int]:
        """The steps of the checkpoint files present, ascending."""
        if not self.dir.is_dir():
            return []
        return sorted(int(m.group(1)) for p in self.dir.iterdir() if (m := _STEP_RE.fullmatch(p.name)))

    def last_step(self) -> int | None:
        """The step ``last`` points to, or None if no checkpoint was completed."""
        pointer = self.dir / "last"
        if not pointer.is_file():
            return None
        try:
            data = json.loads(pointer.read_text())
            return int(data["step"])
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{pointer}: corrupt checkpoint pointer: {e}") from e

    def save(self, state: Mapping[str, Any], step: int, *, replay_buffers: Mapping[str, Any] | None = None) -> Path:
        """Writes a checkpoint and makes it the last one.

        Args:
            state: The state (usually from :meth:`capture`); plain values and tensors only.
            step: The env step (frames collected) it was taken at.
            replay_buffers: Replay buffers to save with it, by name.

        Returns:
            The checkpoint file.
        """
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ValueError(f"checkpoint step must be an integer >= 0, got {step!r}")
        self.dir.mkdir(parents=True, exist_ok=True)
        data = dict(state)
        data["step"] = step
        if replay_buffers:
            replay_dir = self.dir / f"step-{step}.replay"
            for name, rb in replay_buffers.items():
                save_replay_buffer(rb, replay_dir / safe_name(name))
            data["replay_buffers"] = sorted(replay_buffers)
        path = _atomic_write(self.path(step), lambda f: torch.save(data, f))
        _atomic_write_text(self.dir / "last", json.dumps({"step": step, "file": path.name}) + "\n")
        self._prune(step)
        return path

    def _prune(self, last: int) -> None:
        steps = self.steps()
        keep = set(steps[-self.keep :]) | {last}
        for s in steps:
            if s not in keep:
                self.path(s).unlink(missing_ok=True)
        for p in self.dir.glob("step-*.replay"):
            if p.name != f"step-{last}.replay":
                shutil.rmtree(p, ignore_errors=True)

    def load_last(self, *, replay_buffers: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
        """Reads the last completed checkpoint.

        Args:
            replay_buffers: Empty replay buffers to load the checkpoint's buffers into, by name.

        Returns:
            The saved state (with its ``step``), or None if the run has no checkpoint yet.

        Raises:
            FileNotFoundError: If ``last`` points to a missing file, or a requested replay buffer was not saved.
        """
        step = self.last_step()
        if step is None:
            return None
        path = self.path(step)
        if not path.is_file():
            raise FileNotFoundError(f"{self.dir / 'last'} points to {path.name}, which does not exist")
        state = torch.load(path, map_location="cpu", weights_only=True)
        for name, rb in (replay_buffers or {}).items():
            load_replay_buffer(rb, self.dir / f"step-{step}.replay" / safe_name(name))
        return state


# ---------------------------------------------------------------------------------------------------------- metrics
def finished_episodes(data: Any, dt: float, first_episode: int = 0) -> list[dict[str, Any]]:
    """The ``episodes.csv`` rows of the episodes that ended in a collected batch, in the order they ended.

    Args:
        data: A collector batch, ``[B, T]`` (env rows × steps) or ``[T]``, with ``("next", "done")``,
            ``("next", "outcome")``, ``("next", "episode_reward")`` (``RewardSum``) and ``("next", "time")`` (s).
        dt: The env step (s); an episode's steps are its final time over ``dt``.
        first_episode: Episodes logged before this batch; the rows are numbered from ``first_episode + 1``.

    Returns:
        One dict per finished episode: ``episode``, ``outcome`` (``found`` / ``lost`` / ``out`` / ``timeout``),
        ``steps`` and ``reward`` (the undiscounted return). Episodes that end on the same step are in row order.
    """
    from plume_rl.envs.plume_tracing import OUTCOMES

    nxt = data.get("next")
    if nxt.ndim == 2:  # time-major, so that the rows come in the order the episodes ended
        nxt = nxt.transpose(0, 1)
    nxt = nxt.reshape(-1)
    done = nxt.get("done").reshape(-1)
    if not bool(done.any()):
        return []
    outcome = nxt.get("outcome").reshape(-1)[done].tolist()
    reward = nxt.get("episode_reward").reshape(-1)[done].tolist()
    steps = (nxt.get("time").reshape(-1)[done] / dt).round().long().tolist()
    return [
        {"episode": first_episode + i + 1, "outcome": OUTCOMES[o], "steps": k, "reward": r}
        for i, (o, k, r) in enumerate(zip(outcome, steps, reward, strict=True))
    ]


def _check_key(key: Any) -> str:
    if not isinstance(key, str) or not key.startswith(METRIC_NAMESPACES) or key.endswith("/"):
        raise ValueError(f"metric key {key!r} must start with one of {list(METRIC_NAMESPACES)} and name a metric")
    if not _KEY_RE.fullmatch(key):
        raise ValueError(f"metric key {key!r} may hold only letters, digits and '_', '.', '/', '-'")
    return key


def _read_header(path: Path) -> list[str] | None:
    if not path.is_file() or path.stat().st_size == 0:
        return None
    with path.open(newline="", encoding="utf-8") as f:
        return next(csv.reader(f), None)


def _fmt_value(v: Any) -> Any:
    return repr(float(v)) if isinstance(v, float | np.floating) else v


class MetricLogger:
    """Appends a run's metrics to ``metrics.csv`` and TensorBoard, and its episodes to ``episodes.csv``.

    Files are opened in append mode for each write (and flushed), so nothing is ever truncated, a resumed run keeps
    appending, and a crash loses at most the rows being written.

    Args:
        run_dir: The run folder.
        tensorboard: Whether to also write TensorBoard events to ``run_dir/tb``.
    """

    def __init__(self, run_dir: str | os.PathLike, *, tensorboard: bool = True) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.metrics_path = self.run_dir / "metrics.csv"
        self.episodes_path = self.run_dir / "episodes.csv"
        self.tensorboard = tensorboard
        self._writer = None
        self._purge_step: int | None = None
        self._closed = False
        header = _read_header(self.metrics_path)
        if header is not None and header != list(_METRIC_COLUMNS):
            raise ValueError(f"{self.metrics_path}: header {header} is not {list(_METRIC_COLUMNS)}")

    def _tb(self):
        if self._writer is None and self.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.run_dir / "tb"), purge_step=self._purge_step)
        return self._writer

    def log(self, metrics: Mapping[str, float], step: int) -> None:
        """Logs scalar metrics at an env step.

        Args:
            metrics: Values by key; a key is ``<namespace>/<name>`` with namespace ``train``, ``eval``, ``time`` or
                ``pretrain`` (e.g. ``train/loss_actor``, ``eval/success_rate``, ``time/fps``).
            step: The env step (frames collected).

        Raises:
            ValueError: If a key has another namespace or a value is not a number (the message names the key).
        """
        if self._closed:
            raise RuntimeError("MetricLogger is closed")
        rows = []
        for key, value in metrics.items():
            _check_key(key)
            try:
                v = float(value.item() if hasattr(value, "item") else value)
            except (TypeError, ValueError) as e:
                raise ValueError(f"metric {key!r}: value {value!r} is not a number") from e
            rows.append((int(step), key, v))
        if not rows:
            return
        new = _read_header(self.metrics_path) is None
        with self.metrics_path.open("a", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            if new:
                w.writerow(_METRIC_COLUMNS)
            w.writerows((s, k, repr(v)) for s, k, v in rows)
        tb = self._tb()
        if tb is not None:
            for s, k, v in rows:
                tb.add_scalar(k, v, s)
            tb.flush()

    def log_episodes(self, records: Iterable[Mapping[str, Any] | Any]) -> None:
        """Appends finished training episodes to ``episodes.csv``.

        Args:
            records: One mapping (or dataclass) per episode with ``episode`` (int), ``outcome`` (``found``, ``lost``,
                ``out``, ``timeout`` or its code 1-4), ``steps`` (int), ``reward`` (return) and optional extra
                columns. The columns are fixed by the first rows written: later rows may leave extras out but not add
                new ones.

        Raises:
            ValueError: If a required column is missing, an outcome is unknown, or a row has a column the file lacks.
        """
        rows = [asdict(r) if is_dataclass(r) and not isinstance(r, type) else dict(r) for r in records]
        if not rows:
            return
        for r in rows:
            missing = [c for c in _EPISODE_COLUMNS if c not in r]
            if missing:
                raise ValueError(f"{self.episodes_path}: episode record {r} lacks {missing}")
            out = r["outcome"]
            if isinstance(out, int | np.integer | torch.Tensor) and not isinstance(out, bool):
                code = int(out)
                if not 1 <= code <= len(_OUTCOMES):
                    raise ValueError(f"{self.episodes_path}: bad outcome code {code}; expected 1-4")
                r["outcome"] = _OUTCOMES[code - 1]
            elif out not in _OUTCOMES:
                raise ValueError(f"{self.episodes_path}: bad outcome {out!r}; expected one of {list(_OUTCOMES)}")
        header = _read_header(self.episodes_path)
        new = header is None
        if new:
            extras = list(dict.fromkeys(k for r in rows for k in r if k not in _EPISODE_COLUMNS))
            header = [*_EPISODE_COLUMNS, *extras]
        for r in rows:
            unknown = [k for k in r if k not in header]
            if unknown:
                raise ValueError(f"{self.episodes_path}: column(s) {unknown} not in its header {header}")
        with self.episodes_path.open("a", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            if new:
                w.writerow(header)
            for r in rows:
                w.writerow([_fmt_value(_item(r.get(k, ""))) for k in header])

    def truncate_after(self, step: int, *, episode: int | None = None) -> None:
        """Drops log rows written after a checkpoint, before resuming from it (atomic rewrites).

        Args:
            step: The checkpoint's env step: ``metrics.csv`` rows with a larger step are dropped, and TensorBoard
                events from ``step + 1`` on are purged when the writer opens.
            episode: If given, ``episodes.csv`` rows with a larger episode number are dropped too.
        """
        self._purge_step = step + 1
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        _filter_csv(self.metrics_path, lambda r: float(r["step"]) <= step)
        if episode is not None:
            _filter_csv(self.episodes_path, lambda r: int(r["episode"]) <= episode)

    def close(self) -> None:
        """Flushes and closes the TensorBoard writer."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._closed = True

    def __enter__(self) -> MetricLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _item(v: Any) -> Any:
    return v.item() if isinstance(v, torch.Tensor | np.ndarray | np.generic) else v


def _filter_csv(path: Path, keep) -> None:
    if not path.is_file():
        return
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames
        if not header:
            return
        kept = [row for row in reader if keep(row)]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
    w.writeheader()
    w.writerows(kept)
    _atomic_write_text(path, buf.getvalue())


# --------------------------------------------------------------------------------------------------------- progress
class ProgressBar:
    """A tqdm progress bar over env frames that also shows episodes finished and the running success rate.

    Args:
        total_frames: Frames the run will collect.
        initial: Frames already collected (when resuming).
        disable: True/False to force; None (default) shows it only when stderr is a terminal.
    """

    def __init__(self, total_frames: int, *, initial: int = 0, disable: bool | None = None) -> None:
        from tqdm.auto import tqdm

        if disable is None:
            disable = not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
        self.episodes = 0
        self.success_rate = math.nan
        self._bar = tqdm(
            total=total_frames,
            initial=initial,
            unit="frame",
            unit_scale=True,
            dynamic_ncols=True,
            disable=disable,
            file=sys.stderr,
        )

    @property
    def n(self) -> int:
        """Frames counted so far."""
        return int(self._bar.n)

    def update(self, frames: int, *, episodes: int = 0, success_rate: float | None = None) -> None:
        """Advances the bar.

        Args:
            frames: Frames collected since the last update.
            episodes: Episodes finished since the last update.
            success_rate: The running success rate in [0, 1] (shown as a percentage), if known.
        """
        self.episodes += int(episodes)
        if success_rate is not None:
            self.success_rate = float(success_rate)
        postfix = {"episodes": self.episodes}
        if not math.isnan(self.success_rate):
            postfix["success"] = f"{100 * self.success_rate:.1f}%"
        self._bar.set_postfix(postfix, refresh=False)
        self._bar.update(frames)

    def close(self) -> None:
        """Closes the bar."""
        self._bar.close()

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------------------------------------------------ plots
def _moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` values (fewer at the start)."""
    c = np.concatenate([[0.0], np.cumsum(x, dtype=float)])
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def plot_learning_curve(episodes_csv: str | os.PathLike, out_png: str | os.PathLike, *, window: int = 50) -> Path:
    """Plots a training run's moving success rate and return against the episode number, as a PNG (atomically).

    One run's :func:`plume_rl.viz.figures.learning_curves`, titled with the run folder's name.

    Args:
        episodes_csv: A training log (:func:`plume_rl.evaluation.read_training_log`).
        out_png: The image to write (replaced if it exists).
        window: Moving-average window (episodes).

    Returns:
        ``out_png``.
    """
    from plume_rl.viz.figures import learning_curves

    name = Path(episodes_csv).parent.name or "training run"
    return learning_curves({name: episodes_csv}, out=out_png, window=window, title=name)
