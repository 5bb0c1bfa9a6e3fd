"""Collecting expert demonstrations: roll a policy out and write its episodes into a memmap storage on disk."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import LazyMemmapStorage
from torchrl.envs.utils import ExplorationType, set_exploration_type

from plume_rl.config import check, to_jsonable
from plume_rl.demos.store import DEMO_FORMAT, DEMO_VERSION, METADATA_FILE, STORAGE_DIR, TRAJ_KEY
from plume_rl.envs.factory import make_env
from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.envs.scenario import Scenario, load_scenario
from plume_rl.evaluation.rollout import Policy, finished_rows, rollout_steps
from plume_rl.files import atomic_directory
from plume_rl.progress import progress_bar
from plume_rl.transforms.observation import stack_kwargs, standard_transforms

__all__ = ["DemoInfo", "collect_demonstrations"]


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


def collect_demonstrations(
    policy_or_factory: nn.Module | Callable[[Any], Policy],
    scenario: str | os.PathLike | Scenario,
    path: str | os.PathLike,
    *,
    episodes: int,
    seed: int = 0,
    num_envs: int = 64,
    history: int = 0,
    window: int = 5,
    extra_features: tuple[str, ...] | list[str] = (),
    only_successful: bool = False,
    overrides: Mapping[str, Any] | None = None,
    expert_name: str | None = None,
    progress: bool = False,
    spare_plumes: int | None = None,
    deterministic: bool = True,
) -> DemoInfo:
    """Rolls a policy out and writes its episodes into a TorchRL memmap storage at ``path``.

    The env is ``standard_transforms(make_env(scenario, num_envs, seed=seed, **overrides), history=history,
    window=window, extra_features=extra_features)``. Every row runs episodes back to back (``env.step_and_maybe_reset``,
    partial resets) until ``episodes`` episodes have finished; the first ``episodes`` to finish (rows finishing on the
    same step in row order) are kept. Each kept episode is stored as one contiguous trajectory, in finishing order, with
    the usual TorchRL layout: the root observation keys (raw env keys, ``observation``, ``history`` if any, ``is_init``,
    ``episode_reward``, root done flags), ``action``, ``("next", ...)`` with ``reward``, ``done``, ``terminated``,
    ``truncated`` and the next observations, plus :data:`TRAJ_KEY` (``-1, -2, ...``). The last step of every trajectory
    has ``("next", "done")`` set: ``terminated`` for found/lost/out, ``truncated`` for a timeout.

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
        extra_features: Optional observation features (:data:`~plume_rl.transforms.EXTRA_FEATURES`).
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
    check("episodes", episodes, ge=1, integer=True)
    check("num_envs", num_envs, ge=1, integer=True)
    check("window", window, ge=1, integer=True)
    check("history", history, ge=0, integer=True)
    stack = stack_kwargs(history, window, extra_features)
    if not isinstance(policy_or_factory, nn.Module) and not callable(policy_or_factory):
        raise TypeError(f"policy_or_factory must be a TensorDict module or a factory f(env), got {policy_or_factory!r}")
    if os.path.lexists(path):
        raise FileExistsError(f"demonstration directory {str(path)!r} already exists; choose another path")
    overrides = dict(overrides or {})
    sc = load_scenario(scenario, **overrides)
    base = make_env(sc, num_envs, seed=seed, spare_plumes=spare_plumes)
    env = standard_transforms(base, **stack)
    if isinstance(policy_or_factory, nn.Module):
        policy = policy_or_factory
    else:
        policy = policy_or_factory(env)
        if not callable(policy):
            raise TypeError(f"the policy factory {policy_or_factory!r} returned {policy!r}, which is not callable")
    name = expert_name or type(policy).__name__

    with atomic_directory(path) as tmp:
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
            "overrides": to_jsonable(overrides, default=str),
            "seed": seed,
            "num_envs": num_envs,
            "transforms": {"stack": "standard_transforms", **stack, "normalize": True},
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


def _roll_out(
    env: Any, policy: Policy, episodes: int, only_successful: bool, max_steps: int, progress: bool
) -> tuple[list[tuple[TensorDictBase, str]], list[str]]:
    """Runs ``policy`` until ``episodes`` episodes finished; returns the kept ``(episode, outcome)``s and all outcomes.

    The current episode of every row is written into a ``(B, max_steps)`` buffer, one vectorised write per step; a
    finished episode is copied out of its row. Kept episodes get their trajectory id in :data:`TRAJ_KEY`.
    """
    b = env.batch_size[0]
    limit = (episodes // b + 2) * max_steps + 1
    rows = torch.arange(b, device=env.device)
    pos = torch.zeros(b, dtype=torch.long, device=env.device)  # step index within each row's current episode
    buf: TensorDictBase | None = None
    keys: list = []
    kept: list[tuple[TensorDictBase, str]] = []
    outcomes: list[str] = []
    last_report = time.monotonic()
    bar = progress_bar(episodes, unit="episode", desc="demonstrations", show=False if progress else None)
    try:
        for td in rollout_steps(env, policy, env.reset(), limit=limit):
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
            ended = finished_rows(td)
            for i, name in ended:
                outcomes.append(name)
                bar.update()
                if not only_successful or name == "found":
                    ep = buf[i, : int(pos[i]) + 1].clone()
                    ids = torch.full((ep.shape[0],), -(len(kept) + 1), dtype=torch.long, device=ep.device)
                    kept.append((ep.set(TRAJ_KEY, ids), name))
                if len(outcomes) >= episodes:
                    return kept, outcomes
            if ended and progress and time.monotonic() - last_report > 2.0:
                last_report = time.monotonic()
                print(f"demonstrations: {len(outcomes)}/{episodes} episodes, {len(kept)} kept", file=sys.stderr)
            done = td.get(("next", "done")).reshape(b)
            pos = torch.where(done, torch.zeros_like(pos), pos + 1)
        raise RuntimeError(f"only {len(outcomes)} of {episodes} episodes finished within {limit} steps")
    finally:
        bar.close()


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
            storage.set(torch.arange(start, start + size, device="cpu"), data)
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
