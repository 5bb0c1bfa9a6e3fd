"""Resuming a training run: the state of every random number generator, saved replay buffers and checkpoints.

**Nothing is lost or silently overwritten.** Each :meth:`Checkpointer.save` writes ``step-<N>.pt`` atomically
(:func:`plume_rl.files.atomic_write`) and only then points ``last`` at it; replay buffers saved with a checkpoint go
to ``step-<N>.replay/<name>`` (only the newest checkpoint's are kept)::

    checkpoints/
        step-<N>.pt      torch.save of the state captured at env step N
        step-<N>.replay/ replay buffers saved with that checkpoint
        last             JSON pointer {"step": N, "file": "step-N.pt"} to the newest complete checkpoint

**Resuming.** :meth:`Checkpointer.capture` gathers the ``state_dict()`` of modules, optimisers and target networks,
plain counters and the state of every random number generator (Python ``random``, NumPy's global generator, torch's
CPU (and CUDA, if initialised) generators and any given ``torch.Generator``); :meth:`Checkpointer.restore` puts them
back, so that a resumed run draws the same random numbers as an uninterrupted one.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from plume_rl.config import check
from plume_rl.files import atomic_directory, atomic_write, atomic_write_text, safe_name, set_aside_copies

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "Checkpointer",
    "load_replay_buffer",
    "rng_state",
    "save_replay_buffer",
    "set_rng_state",
]

#: The ``format`` entry of every state captured by :meth:`Checkpointer.capture`.
CHECKPOINT_FORMAT = "plume-rl/checkpoint"
#: The version of the checkpoint layout this code writes and reads.
CHECKPOINT_VERSION = 1

_REPLAY_MARKER = "plume_rl_replay.json"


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
    with atomic_directory(path, replace=True) as tmp:
        n = len(rb)
        if n:  # torchrl cannot dump an empty (uninitialised) storage
            rb.dumps(tmp / "buffer")
        atomic_write_text(tmp / _REPLAY_MARKER, json.dumps({"len": n, "type": type(rb).__name__}) + "\n")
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
        aside = [p for p in set_aside_copies(path) if (p / _REPLAY_MARKER).is_file()]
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
        check("keep", keep, ge=1, integer=True)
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
        check("checkpoint step", step, ge=0, integer=True)
        self.dir.mkdir(parents=True, exist_ok=True)
        data = dict(state)
        data["step"] = step
        if replay_buffers:
            replay_dir = self.dir / f"step-{step}.replay"
            for name, rb in replay_buffers.items():
                save_replay_buffer(rb, replay_dir / safe_name(name))
            data["replay_buffers"] = sorted(replay_buffers)
        path = atomic_write(self.path(step), lambda f: torch.save(data, f))
        atomic_write_text(self.dir / "last", json.dumps({"step": step, "file": path.name}) + "\n")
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
