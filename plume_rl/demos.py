"""Expert demonstrations on disk, in TorchRL replay-buffer storage.

:func:`collect_demonstrations` rolls a policy (typically the DP expert) out in the batched env under the standard
observation stack and writes every finished episode, as one contiguous trajectory, into a
:class:`~torchrl.data.LazyMemmapStorage` on disk. :func:`load_demonstrations` reopens it, memory-mapped, as a
:class:`~torchrl.data.TensorDictReplayBuffer`; :func:`extend_buffer` copies it into a training buffer that later also
receives online data.

A demonstration directory holds::

    <path>/demos.json     metadata (format, expert, scenario, transforms, counts, keys and shapes)
    <path>/storage/       the LazyMemmapStorage: one memmap file per key, TensorDict's meta.json and
                          torchrl's storage_metadata.json (written by ``storage.dumps``)

Every transition carries the trajectory id ``"episode"`` (int64, one scalar per transition): ``-1, -2, ...`` in the
order the episodes finished. The ids are negative so that they never equal the ids TorchRL gives online data later
(``("collector", "traj_ids")`` and ``TrajCounter`` count from 0, and restart at 0 for every new collector), so a
:class:`~torchrl.data.SliceSampler` over a buffer holding both never joins an expert episode to an online one.
"""

from __future__ import annotations

import bisect
import contextlib
import json
import os
import secrets
import shutil
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import (
    LazyMemmapStorage,
    RandomSampler,
    ReplayBuffer,
    SliceSampler,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter
from torchrl.envs.utils import ExplorationType, set_exploration_type

from plume_rl.envs.factory import make_env
from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.envs.scenario import Scenario, load_scenario
from plume_rl.transforms.observation import standard_transforms

__all__ = [
    "DEMO_FORMAT",
    "DEMO_VERSION",
    "METADATA_FILE",
    "STORAGE_DIR",
    "TRAJ_KEY",
    "DemoInfo",
    "collect_demonstrations",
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

_Policy = Callable[[TensorDictBase], TensorDictBase]


@dataclass(frozen=True)
class DemoInfo:
    """What :func:`collect_demonstrations` wrote.

    Attributes:
        path: The demonstration directory.
        episodes: Episodes stored.
        episodes_run: Episodes rolled out (more than ``episodes`` with ``only_successful``).
        steps: Transitions stored (the storage's size).
        outcome_counts: Outcomes of all episodes run (``found``, ``lost``, ``out``, ``timeout``).
        success_rate: Fraction of the episodes run that found the source.
        id_range: ``(lowest, highest)`` trajectory id stored, e.g. ``(-12, -1)``.
        metadata: The full content of ``demos.json``.
    """

    path: Path
    episodes: int
    episodes_run: int
    steps: int
    outcome_counts: dict[str, int]
    success_rate: float
    id_range: tuple[int, int]
    metadata: dict[str, Any] = field(repr=False)


# ---------------------------------------------------------------------------------------------------------- writing
def collect_demonstrations(
    policy_or_factory: nn.Module | Callable[[Any], _Policy],
    scenario: str | os.PathLike | Scenario,
    path: str | os.PathLike,
    *,
    episodes: int,
    seed: int = 0,
    num_envs: int = 64,
    history: int = 0,
    window: int = 5,
    only_successful: bool = False,
    overrides: Mapping[str, Any] | None = None,
    expert_name: str | None = None,
    progress: bool = False,
    spare_plumes: int | None = None,
    deterministic: bool = True,
) -> DemoInfo:
    """Rolls a policy out and writes its episodes into a TorchRL memmap storage at ``path``.

    The env is ``standard_transforms(make_env(scenario, num_envs, seed=seed, **overrides), history=history,
    window=window)``. Every row runs episodes back to back (``env.step_and_maybe_reset``, partial resets) until
    ``episodes`` episodes have finished; the first ``episodes`` to finish (rows finishing on the same step in row
    order) are kept. Each kept episode is stored as one contiguous trajectory, in finishing order, with the usual
    TorchRL layout: the root observation keys (raw env keys, ``observation``, ``history`` if any, ``is_init``,
    ``episode_reward``, root done flags), ``action``, ``("next", ...)`` with ``reward``, ``done``, ``terminated``,
    ``truncated`` and the next observations, plus :data:`TRAJ_KEY` (``-1, -2, ...``). The last step of every
    trajectory has ``("next", "done")`` set: ``terminated`` for found/lost/out, ``truncated`` for a timeout.

    The directory is built next to ``path`` (``.<name>.tmp-XXXX``) and renamed to ``path`` at the end, so ``path``
    either does not exist or holds a complete set; nothing is left behind on failure. The episodes are gathered in
    memory before they are written (the storage is sized to exactly the number of transitions kept).

    Args:
        policy_or_factory: A policy (a TensorDict module writing ``action``), or a factory ``f(env) -> policy``
            called with the transformed env (e.g. ``DPExpert`` or a registry spec's ``build``).
        scenario: A built-in scenario name, a YAML path or a :class:`Scenario`.
        path: The demonstration directory to create; must not exist.
        episodes: Episodes to roll out (>= 1).
        seed: Seed of the env.
        num_envs: Vehicles run in parallel (a multiple of the scenario's ``vehicles_per_plume``).
        history: ``(o, a)`` pairs in the ``history`` entry (0: none), as in :func:`standard_transforms`.
        window: Steps over which the course feature is measured.
        only_successful: Store only the episodes that found the source (``episodes`` still counts all episodes run).
        overrides: Scenario values to replace, e.g. ``{"max_steps": 200}``.
        expert_name: Name recorded in the metadata; default the policy's class name.
        progress: Print progress to stderr.
        spare_plumes: Passed to :func:`make_env`.
        deterministic: Run the policy under ``ExplorationType.DETERMINISTIC`` (else its exploration is left as is).

    Returns:
        A summary of what was written.

    Raises:
        FileExistsError: If ``path`` exists (raised before anything is rolled out).
        FileNotFoundError: If the scenario is unknown (raised before anything is rolled out).
        ValueError: If an argument or a scenario value is invalid (raised before anything is rolled out).
        TypeError: If ``policy_or_factory`` is neither a module nor a callable, or the factory returns a non-callable.
        RuntimeError: If no episode is kept (``only_successful`` and none found), or the episodes do not finish.
    """
    path = Path(path)
    _check_positive("episodes", episodes)
    _check_positive("num_envs", num_envs)
    _check_positive("window", window)
    if isinstance(history, bool) or not isinstance(history, int) or history < 0:
        raise ValueError(f"history must be an int >= 0, got {history!r}")
    if not isinstance(policy_or_factory, nn.Module) and not callable(policy_or_factory):
        raise TypeError(f"policy_or_factory must be a TensorDict module or a factory f(env), got {policy_or_factory!r}")
    if os.path.lexists(path):
        raise FileExistsError(f"demonstration directory {str(path)!r} already exists; choose another path")
    overrides = dict(overrides or {})
    sc = load_scenario(scenario, **overrides)
    base = make_env(sc, num_envs, seed=seed, spare_plumes=spare_plumes)
    env = standard_transforms(base, history=history, window=window)
    if isinstance(policy_or_factory, nn.Module):
        policy = policy_or_factory
    else:
        policy = policy_or_factory(env)
        if not callable(policy):
            raise TypeError(f"the policy factory {policy_or_factory!r} returned {policy!r}, which is not callable")
    name = expert_name or type(policy).__name__

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _make_temp_dir(path)
    try:
        mode = set_exploration_type(ExplorationType.DETERMINISTIC) if deterministic else contextlib.nullcontext()
        with torch.no_grad(), mode:
            kept, outcomes = _roll_out(env, policy, episodes, only_successful, sc.max_steps, progress)
        if not kept:
            raise RuntimeError(
                f"no episode to store: none of the {episodes} episodes run found the source (only_successful=True)"
            )
        steps = _write_storage(kept, tmp / STORAGE_DIR)
        counts = {o: outcomes.count(o) for o in OUTCOMES[1:]}
        meta = {
            "format": DEMO_FORMAT,
            "version": DEMO_VERSION,
            "expert": name,
            "scenario": sc.name,
            "scenario_source": scenario.name if isinstance(scenario, Scenario) else str(scenario),
            "overrides": _jsonable(overrides),
            "seed": seed,
            "num_envs": num_envs,
            "transforms": {"stack": "standard_transforms", "history": history, "window": window, "normalize": True},
            "max_steps": sc.max_steps,
            "dt": sc.dt,
            "only_successful": only_successful,
            "deterministic": deterministic,
            "episodes_run": len(outcomes),
            "episodes": len(kept),
            "steps": steps,
            "outcome_counts": counts,
            "stored_outcome_counts": {o: sum(1 for _, k in kept if k == o) for o in OUTCOMES[1:]},
            "success_rate": counts["found"] / len(outcomes),
            "mean_length": steps / len(kept),
            "traj_key": TRAJ_KEY,
            "id_range": [-len(kept), -1],
            "id_convention": "negative: -1, -2, ... in finishing order; online ids (collector, TrajCounter) are >= 0",
            "storage": {"dir": STORAGE_DIR, "class": "LazyMemmapStorage", "ndim": 1, "max_size": steps},
            "keys": _key_table(kept[0][0]),
            "versions": _versions(),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        (tmp / METADATA_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        del kept
        if os.path.lexists(path):
            raise FileExistsError(f"demonstration directory {str(path)!r} appeared while collecting; kept it as is")
        os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return DemoInfo(
        path=path,
        episodes=meta["episodes"],
        episodes_run=meta["episodes_run"],
        steps=steps,
        outcome_counts=counts,
        success_rate=meta["success_rate"],
        id_range=(-meta["episodes"], -1),
        metadata=meta,
    )


def _make_temp_dir(path: Path) -> Path:
    """Creates ``.<name>.tmp-XXXXXXXX`` next to ``path`` (with the umask's permissions, unlike ``mkdtemp``)."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.tmp-{secrets.token_hex(4)}"
        try:
            tmp.mkdir()
            return tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"could not create a temporary directory next to {str(path)!r}")


def _check_positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")


def _roll_out(
    env: Any, policy: _Policy, episodes: int, only_successful: bool, max_steps: int, progress: bool
) -> tuple[list[tuple[TensorDictBase, str]], list[str]]:
    """Runs ``policy`` until ``episodes`` episodes finished; returns the kept ``(episode, outcome)``s and all outcomes.

    The current episode of every row is written into a ``(B, max_steps)`` buffer, one vectorised write per step; a
    finished episode is copied out of its row. Kept episodes get their trajectory id in :data:`TRAJ_KEY`.
    """
    b = env.batch_size[0]
    limit = (episodes // b + 2) * max_steps + 1
    rows = torch.arange(b)
    pos = torch.zeros(b, dtype=torch.long)  # step index within each row's current episode
    buf: TensorDictBase | None = None
    keys: list = []
    kept: list[tuple[TensorDictBase, str]] = []
    outcomes: list[str] = []
    last_report = time.monotonic()
    td = env.reset()
    for _ in range(limit):
        td = policy(td)
        td, nxt = env.step_and_maybe_reset(td)
        if buf is None:
            keys = sorted(td.keys(True, True), key=str)
            buf = td.select(*keys).unsqueeze(1).expand(b, max_steps).clone()
        elif sorted(td.keys(True, True), key=str) != keys:
            raise RuntimeError(
                f"the rollout's keys changed between steps: {sorted(map(str, td.keys(True, True)))} != "
                f"{sorted(map(str, keys))}; a policy must write the same keys every step"
            )
        if int(pos.max()) >= max_steps:
            raise RuntimeError(f"an episode ran past max_steps={max_steps} without a done flag")
        buf[rows, pos] = td.select(*keys)
        done = td.get(("next", "done")).reshape(b)
        if done.any():
            outcome = td.get(("next", "outcome")).reshape(b)
            for i in done.nonzero().flatten().tolist():
                name = OUTCOMES[int(outcome[i])]
                outcomes.append(name)
                if not only_successful or name == "found":
                    ep = buf[i, : int(pos[i]) + 1].clone()
                    ep.set(TRAJ_KEY, torch.full((ep.shape[0],), -(len(kept) + 1), dtype=torch.long))
                    kept.append((ep, name))
                if len(outcomes) >= episodes:
                    return kept, outcomes
            if progress and time.monotonic() - last_report > 2.0:
                last_report = time.monotonic()
                print(f"demonstrations: {len(outcomes)}/{episodes} episodes, {len(kept)} kept", file=sys.stderr)
        pos = torch.where(done, torch.zeros_like(pos), pos + 1)
        td = nxt
    raise RuntimeError(f"only {len(outcomes)} of {episodes} episodes finished within {limit} steps")


def _write_storage(kept: list[tuple[TensorDictBase, str]], directory: Path, chunk: int = 65536) -> int:
    """Writes the episodes, in order, into a LazyMemmapStorage of exactly their total length at ``directory``."""
    steps = sum(ep.shape[0] for ep, _ in kept)
    storage = LazyMemmapStorage(steps, scratch_dir=directory, existsok=False)
    start, group, size = 0, [], 0
    for i, (ep, _) in enumerate(kept):
        group.append(ep)
        size += ep.shape[0]
        if size >= chunk or i == len(kept) - 1:
            data = torch.cat(group) if len(group) > 1 else group[0]
            storage.set(torch.arange(start, start + size), data)
            start, group, size = start + size, [], 0
    storage.dumps(directory)  # zero-copy: the files already live there; adds storage_metadata.json
    return steps


def _key_table(td: TensorDictBase) -> list[dict[str, Any]]:
    """Per-transition shape and dtype of every stored entry (``td`` is one episode)."""
    rows = []
    for key, leaf in sorted(td.items(True, True), key=lambda kv: str(kv[0])):
        key = list(key) if isinstance(key, tuple) else [key]
        rows.append({"key": key, "shape": list(leaf.shape[1:]), "dtype": str(leaf.dtype).removeprefix("torch.")})
    return rows


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def _versions() -> dict[str, str]:
    import tensordict
    import torchrl

    import plume_rl

    return {
        "plume_rl": plume_rl.__version__,
        "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__,
        "torch": torch.__version__,
    }


# ---------------------------------------------------------------------------------------------------------- reading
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
        _check_positive("slice_len", slice_len)
        if batch_size is not None and batch_size % slice_len:
            raise ValueError(f"batch_size={batch_size} must be a multiple of slice_len={slice_len}")
    if batch_size is not None:
        _check_positive("batch_size", batch_size)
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
    _check_positive("chunk_size", chunk_size)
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
