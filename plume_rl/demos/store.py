"""Reading expert demonstrations back: the on-disk format, and TorchRL replay buffers over it."""

from __future__ import annotations

import bisect
import json
import os
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import (
    LazyMemmapStorage,
    RandomSampler,
    ReplayBuffer,
    SliceSampler,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from plume_rl.config import check

__all__ = [
    "DEMO_FORMAT",
    "DEMO_VERSION",
    "METADATA_FILE",
    "STORAGE_DIR",
    "TRAJ_KEY",
    "extend_buffer",
    "load_demonstrations",
    "read_demonstrations",
    "read_metadata",
]

#: The ``format`` entry of ``demos.json``.
DEMO_FORMAT = "plume-rl-demonstrations"
#: The layout version this module writes and reads.
DEMO_VERSION = 1
#: The metadata file inside a demonstration directory.
METADATA_FILE = "demos.json"
#: The storage folder inside a demonstration directory.
STORAGE_DIR = "storage"
#: The trajectory-id key: int64, one scalar per transition, negative (``-1, -2, ...`` in finishing order).
TRAJ_KEY = "episode"


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """Reads and checks ``demos.json`` of a demonstration directory.

    Args:
        path: The demonstration directory.

    Returns:
        The metadata.

    Raises:
        FileNotFoundError: If the directory, ``demos.json`` or the storage folder is missing.
        ValueError: If ``demos.json`` is not valid JSON or not a plume-rl demonstration of a supported version.
    """
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"demonstration directory {str(path)!r} does not exist (or is not a directory)")
    file = path / METADATA_FILE
    if not file.is_file():
        raise FileNotFoundError(f"{str(file)!r} is missing: {str(path)!r} is not a demonstration directory")
    try:
        meta = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{str(file)!r} is not valid JSON: {e}") from e
    if not isinstance(meta, dict) or meta.get("format") != DEMO_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise ValueError(f"{str(file)!r} has format {got!r}, expected {DEMO_FORMAT!r}")
    if meta.get("version") != DEMO_VERSION:
        raise ValueError(f"{str(file)!r} has version {meta.get('version')!r}; this plume-rl reads {DEMO_VERSION}")
    for k in ("steps", "episodes", "storage"):
        if k not in meta:
            raise ValueError(f"{str(file)!r} lacks the entry {k!r}")
    storage_dir = path / meta["storage"]["dir"]
    if not (storage_dir / "storage_metadata.json").is_file():
        raise FileNotFoundError(f"{str(storage_dir)!r} is missing or incomplete (no storage_metadata.json)")
    return meta


def _open_storage(path: Path, meta: dict[str, Any]) -> LazyMemmapStorage:
    """Reopens the memmap storage in place (no copy), checking its size against the metadata."""
    directory = path / meta["storage"]["dir"]
    storage = LazyMemmapStorage(meta["steps"], scratch_dir=directory, existsok=True)
    try:
        storage.loads(directory)  # same path as scratch_dir: TensorDict.load_memmap, memory-mapped, no copy
    except Exception as e:
        raise ValueError(f"cannot open the demonstration storage {str(directory)!r}: {e}") from e
    n = storage._storage.shape[0]
    if n != meta["steps"] or len(storage) != meta["steps"]:
        raise ValueError(
            f"the storage {str(directory)!r} holds {n} slots ({len(storage)} filled) but "
            f"{str(path / METADATA_FILE)!r} says {meta['steps']} steps"
        )
    if TRAJ_KEY not in storage._storage.keys():
        raise ValueError(f"the storage {str(directory)!r} has no trajectory-id key {TRAJ_KEY!r}")
    return storage


def read_demonstrations(path: str | os.PathLike) -> tuple[TensorDictBase, dict[str, Any]]:
    """The stored transitions as one memory-mapped TensorDict ``[steps]``, and the metadata.

    The tensors are memory maps of the files on disk: index them to read; do not write into them.

    Args:
        path: The demonstration directory.

    Returns:
        ``(data, metadata)``.
    """
    path = Path(path)
    meta = read_metadata(path)
    storage = _open_storage(path, meta)
    return storage._storage, meta


def load_demonstrations(
    path: str | os.PathLike,
    *,
    batch_size: int | None = None,
    slice_len: int | None = None,
    sampler: Sampler | None = None,
) -> tuple[ReplayBuffer, dict[str, Any]]:
    """Reopens demonstrations as a read-only :class:`~torchrl.data.TensorDictReplayBuffer` over the memmap storage.

    Nothing is copied into memory: the storage's tensors are memory maps of the files in ``path``. The buffer's
    writer is :class:`~torchrl.data.replay_buffers.writers.ImmutableDatasetWriter` (``extend`` raises), so the files
    are never modified; use :func:`extend_buffer` to put the demonstrations into a training buffer instead.

    Args:
        path: The demonstration directory written by :func:`collect_demonstrations`.
        batch_size: Default batch size of ``sample()`` (transitions; a multiple of ``slice_len`` if given).
        slice_len: If given, sample slices of this many consecutive steps of one episode with
            ``SliceSampler(slice_len=slice_len, traj_key="episode", strict_length=False)`` (episodes shorter than
            ``slice_len`` give shorter slices, so a batch can hold fewer transitions than asked).
        sampler: A sampler to use instead (exclusive with ``slice_len``); default ``RandomSampler``.

    Returns:
        ``(buffer, metadata)``.

    Raises:
        FileNotFoundError: If ``path``, its ``demos.json`` or its storage is missing.
        ValueError: If ``demos.json`` is corrupt or of another format, or the arguments conflict.
    """
    if slice_len is not None and sampler is not None:
        raise ValueError(f"give slice_len ({slice_len}) or sampler ({sampler!r}), not both")
    if slice_len is not None:
        check("slice_len", slice_len, ge=1, integer=True)
        if batch_size is not None and batch_size % slice_len:
            raise ValueError(f"batch_size={batch_size} must be a multiple of slice_len={slice_len}")
    if batch_size is not None:
        check("batch_size", batch_size, ge=1, integer=True)
    path = Path(path)
    meta = read_metadata(path)
    storage = _open_storage(path, meta)
    if sampler is None:
        sampler = (
            SliceSampler(slice_len=slice_len, traj_key=TRAJ_KEY, strict_length=False)
            if slice_len is not None
            else RandomSampler()
        )
    rb = TensorDictReplayBuffer(
        storage=storage, sampler=sampler, writer=ImmutableDatasetWriter(), batch_size=batch_size
    )
    return rb, meta


def extend_buffer(
    rb: ReplayBuffer,
    path: str | os.PathLike,
    *,
    traj_key: str | tuple[str, ...] = TRAJ_KEY,
    chunk_size: int = 65536,
) -> int:
    """Copies demonstrations into an existing replay buffer, e.g. a training buffer that also gets online data.

    The episodes are appended, in order and contiguous, by ``rb.extend`` in chunks of at most ``chunk_size``
    transitions (whole episodes). Their ids stay negative, so online data whose trajectory ids count from 0 never
    merges with them under a ``SliceSampler`` reading the same ``traj_key``. If ``traj_key`` is not ``"episode"``
    (e.g. ``("collector", "traj_ids")``), the ids are also written under that key. If the buffer's storage already
    holds data, only its keys are copied (each must be present in the demonstrations); else the demonstrations
    define the layout, and online data must then carry the same keys, including a 1-D ``traj_key``.

    Args:
        rb: The destination buffer; its storage must be 1-D (``ndim=1``) and large enough for the demonstrations
            plus whatever it already holds, or the writer wraps around and overwrites them.
        path: The demonstration directory.
        traj_key: The key the buffer's ``SliceSampler`` reads trajectory ids from.
        chunk_size: Transitions copied per ``extend`` call.

    Returns:
        The number of transitions added.

    Raises:
        ValueError: If the storage is not 1-D, too small, or lacks/has keys incompatible with the demonstrations.
    """
    check("chunk_size", chunk_size, ge=1, integer=True)
    data, meta = read_demonstrations(path)
    n = data.shape[0]
    storage = rb.storage
    if getattr(storage, "ndim", 1) != 1:
        raise ValueError(f"the buffer's storage has ndim={storage.ndim}; demonstrations need a 1-D (ndim=1) storage")
    capacity = getattr(storage, "max_size", None)
    if capacity is not None and len(storage) + n > capacity:
        raise ValueError(
            f"the buffer holds {len(storage)} of {capacity} transitions; the {n} demonstration steps in "
            f"{str(path)!r} would overwrite data (make the storage larger)"
        )
    select = None
    if getattr(storage, "initialized", False) and isinstance(getattr(storage, "_storage", None), TensorDictBase):
        wanted = [k for k in storage._storage.keys(True, True) if k != "index"]
        have = set(data.keys(True, True)) | {traj_key}
        missing = [k for k in wanted if k not in have]
        if missing:
            raise ValueError(
                f"the buffer's storage has keys the demonstrations in {str(path)!r} lack: {sorted(map(str, missing))}"
            )
        select = wanted
    ids = data.get(TRAJ_KEY)
    ends = (torch.nonzero(ids[1:] != ids[:-1]).flatten() + 1).tolist() + [n]
    start = 0
    while start < n:
        # the last episode end within chunk_size of start, or the next end if one episode is longer
        j = bisect.bisect_right(ends, start + chunk_size) - 1
        stop = ends[j] if j >= 0 and ends[j] > start else ends[bisect.bisect_right(ends, start)]
        chunk = data[start:stop].clone()
        if traj_key != TRAJ_KEY:
            chunk.set(traj_key, chunk.get(TRAJ_KEY).clone())
        if select is not None:
            chunk = chunk.select(*select)
        rb.extend(chunk)
        start = stop
    return n
