"""The evaluation protocol behind Table I of Hu, Song & Chen (2019): fixed episodes from seeds of their own.

**Seeds.** Evaluation episodes come from their own seeds, disjoint from every training seed: wave ``w`` of an
evaluation with seed ``s`` resets the env with :func:`evaluation_seed` ``(s, w) = 2**40 + s·2**20 + w``, and training
recipes take seeds below ``2**40`` (:func:`check_training_seed`).

**Waves.** :func:`evaluate` runs the episodes in waves of ``B`` (``num_envs``) parallel vehicles: for wave ``w`` the
env is reseeded and fully reset, then stepped (no automatic reset) until every row has finished; a row that finishes
early keeps stepping, but its later steps are ignored. Episode ``i = w·B + row``; the first ``episodes`` are kept.
Since the env's randomness depends only on the seed (policies have their own generators), every policy evaluated with
the same scenario, ``seed`` and ``num_envs`` meets exactly the same episodes: same sources, same starts, same plumes.

**Workers.** The waves are independent, so ``workers > 1`` runs them in that many one-thread processes
(:mod:`plume_rl.evaluation.workers`), with the same records as one process gives.
"""

from __future__ import annotations

import os
import pickle
import sys
import time
from collections.abc import Iterator
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from plume_rl.config import check
from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.envs.scenario import Scenario
from plume_rl.evaluation.report import EvaluationReport
from plume_rl.evaluation.rollout import EpisodeRecord, rollout_steps
from plume_rl.evaluation.seeds import evaluation_seed
from plume_rl.evaluation.workers import shutdown_pool, wave_pool
from plume_rl.progress import progress_bar

__all__ = [
    "EpisodeObserver",
    "Evaluation",
    "evaluate",
    "prepare_evaluation",
]

_NAN = float("nan")


class EpisodeObserver(Protocol):
    """What :meth:`Evaluation.run` tells an observer (e.g. a rerun logger) about each wave."""

    def on_reset(self, wave: int, env: EnvBase, policy: TensorDictModuleBase, td: TensorDictBase) -> None:
        """Wave ``wave`` has just been reset; ``td`` holds its first observations."""
        ...

    def on_step(self, wave: int, step: int, td: TensorDictBase, active: torch.Tensor) -> None:
        """Step ``step`` (1-based) was taken.

        ``td`` holds the action and ``next``; ``active`` ``(B,)`` marks the rows whose episodes were still running
        during the step (the rest have finished and are ignored).
        """
        ...


@dataclass
class Evaluation:
    """An evaluation whose inputs are all checked and whose env and policy are built: :meth:`run` runs it.

    Made by :func:`prepare_evaluation`; :func:`evaluate` is ``prepare_evaluation(...).run()``. Preparing several
    evaluations before running any lets a caller (the CLI) reject bad input before spending time on episodes.

    Attributes:
        policy_name: The policy's name.
        env: The transformed env (``B = num_envs`` rows, no spare plumes).
        policy: The policy module.
        episodes: Episodes to run.
        seed: Evaluation seed.
        scenario_source: The scenario as given.
        overrides: Scenario overrides.
        transforms: Keyword arguments of ``standard_transforms``.
        policy_source: A trained policy's file, else ``None``.
        scenario: The scenario as given (a name, a path or a :class:`~plume_rl.envs.Scenario`): the workers build
            their envs from it.
        workers: Processes that run the waves (1: this one).
    """

    policy_name: str
    env: EnvBase
    policy: TensorDictModuleBase
    episodes: int
    seed: int
    scenario_source: str
    overrides: dict[str, Any]
    transforms: dict[str, Any]
    policy_source: str | None = None
    scenario: str | os.PathLike | Scenario | None = None
    workers: int = 1

    @property
    def num_envs(self) -> int:
        """The wave size ``B``."""
        return self.env.batch_size[0]

    @property
    def waves(self) -> int:
        """Number of waves, ``ceil(episodes / B)``."""
        return -(-self.episodes // self.num_envs)

    @torch.no_grad()
    def _wave(self, w: int, observer: EpisodeObserver | None = None) -> tuple[list[EpisodeRecord], int]:
        env, policy, b = self.env, self.policy, self.num_envs
        sc = env.scenario
        env.set_seed(evaluation_seed(self.seed, w))
        first = env.reset()
        source = first.get(("truth", "source")).clone()
        start = first.get("position").clone()
        pos = start
        dev = start.device
        finished = torch.zeros(b, dtype=torch.bool, device=dev)
        steps = torch.zeros(b, dtype=torch.long, device=dev)
        ret = torch.zeros(b, device=dev)
        path = torch.zeros(b, device=dev)
        outcome = torch.zeros(b, dtype=torch.long, device=dev)
        if observer is not None:
            observer.on_reset(w, env, policy, first)
        limit = sc.max_steps + 1  # the env truncates every row at max_steps; one more is a safety margin
        for n, td in enumerate(rollout_steps(env, policy, first, limit=limit, auto_reset=False), start=1):
            nxt = td.get("next")
            active = ~finished
            new = nxt.get("position")
            ret += torch.where(active, nxt.get("reward").reshape(b), 0.0)
            path += torch.where(active, (new - pos).norm(dim=-1), 0.0)
            steps += active.long()
            done = nxt.get("done").reshape(b) & active
            outcome = torch.where(done, nxt.get("outcome").reshape(b), outcome)
            if observer is not None:
                observer.on_step(w, n, td, active)
            finished |= done
            if bool(finished.all()):
                break
            pos = new
        else:
            raise RuntimeError(f"wave {w}: {int((~finished).sum())} rows did not finish within {limit} steps")
        dist = (start - source).norm(dim=-1)
        cols = [t.cpu().tolist() for t in (outcome, steps, ret, path, dist)]
        src, st = source.cpu().tolist(), start.cpu().tolist()
        out = []
        for row, (o, k, r, p, d) in enumerate(zip(*cols, strict=True)):
            name = OUTCOMES[o]
            ok = name == "found"
            out.append(
                EpisodeRecord(
                    outcome=name,
                    steps=k,
                    reward=r,
                    index=w * b + row,
                    wave=w,
                    row=row,
                    path_length=p,
                    straight_distance=d,
                    path_efficiency=d / p if ok and p > 0 else _NAN,
                    time_to_source=k * sc.dt if ok else _NAN,
                    source_x=src[row][0],
                    source_y=src[row][1],
                    start_x=st[row][0],
                    start_y=st[row][1],
                )
            )
        return out, n * b

    def _waves(self, observer: EpisodeObserver | None) -> Iterator[tuple[list[EpisodeRecord], int]]:
        """Each wave's records and vehicle steps, in wave order: run here, or by the worker processes.

        A single wave runs here whatever ``workers`` says: there is nothing to share, and the records are the same.
        """
        if self.workers == 1 or self.waves == 1:
            for w in range(self.waves):
                yield self._wave(w, observer)
            return
        if self.scenario is None:  # before any worker starts
            raise ValueError("an Evaluation runs in workers only as prepare_evaluation makes it (with its scenario)")
        job, payload = replace(self, env=None, policy=None, workers=1), pickle.dumps(self.policy)
        where = (self.num_envs, str(self.env.device))
        pool = wave_pool(self.workers)
        futures = [pool.submit(_remote_wave, job, payload, *where, w) for w in range(self.waves)]
        try:
            for future in futures:
                yield future.result()
        except BrokenProcessPool:
            shutdown_pool()  # a worker died (e.g. killed for memory): the next evaluation starts a new pool
            raise
        finally:
            for future in futures:
                future.cancel()

    def run(self, *, progress: bool = False, observer: EpisodeObserver | None = None) -> EvaluationReport:
        """Runs the waves and returns the report.

        Trained stochastic policies act deterministically (``ExplorationType.DETERMINISTIC``).

        Args:
            progress: Print one line per wave on stderr (for logs); without it, a progress bar shows on a terminal.
            observer: Sees every wave's reset and steps (e.g. a
                :class:`~plume_rl.viz.rerun_log.RerunEpisodeLogger`); ``None`` costs nothing. It needs the waves in
                this process (``workers`` 1).

        Raises:
            ValueError: If an observer is given with ``workers > 1``.
        """
        if observer is not None and self.workers > 1:
            raise ValueError(f"an observer sees the waves in this process: use workers=1, not {self.workers}")
        records: list[EpisodeRecord] = []
        vehicle_steps = 0
        was_training = self.policy.training
        self.policy.eval()
        start = time.perf_counter()
        bar = progress_bar(self.episodes, unit="episode", desc=self.policy_name, show=False if progress else None)
        try:
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                for w, (recs, n) in enumerate(self._waves(observer)):
                    records += recs
                    vehicle_steps += n
                    bar.update(min(len(recs), self.episodes - bar.n))
                    if progress:
                        print(
                            f"{self.policy_name}: wave {w + 1}/{self.waves} done, "
                            f"{min(len(records), self.episodes)} episodes, {time.perf_counter() - start:.1f} s",
                            file=sys.stderr,
                        )
        finally:
            bar.close()
            self.policy.train(was_training)
        wall = time.perf_counter() - start
        return EvaluationReport(
            policy=self.policy_name,
            scenario=self.env.scenario.name,
            seed=self.seed,
            episodes=self.episodes,
            num_envs=self.num_envs,
            records=tuple(records[: self.episodes]),
            wall_time_s=wall,
            vehicle_steps=vehicle_steps,
            waves=self.waves,
            device=str(self.env.device),
            scenario_source=self.scenario_source,
            overrides=dict(self.overrides),
            transforms=dict(self.transforms),
            policy_source=self.policy_source,
        )


def _build_env(
    scenario: str | os.PathLike | Scenario,
    num_envs: int,
    *,
    seed: int,
    device: str,
    overrides: dict[str, Any],
    transforms: dict[str, Any],
    name: str,
) -> EnvBase:
    """The evaluation env: ``num_envs`` rows, no spare plumes, the policy's standard transforms."""
    from plume_rl.envs.factory import make_env
    from plume_rl.transforms import standard_transforms

    base = make_env(scenario, num_envs, seed=evaluation_seed(seed, 0), device=device, spare_plumes=0, **overrides)
    try:
        return standard_transforms(base, **transforms)
    except TypeError as e:
        raise ValueError(f"policy '{name}': bad transforms {transforms}: {e}") from e


def _check_self_contained(policy: TensorDictModuleBase, name: str, workers: int) -> None:
    """Workers run the waves on copies of the policy: it must not hold an env or draw from a generator of its own."""
    for sub_name, module in policy.named_modules():
        where = f" ({sub_name})" if sub_name else ""
        if isinstance(module, EnvBase):
            raise ValueError(
                f"policy '{name}' holds an env of its own{where}, which worker processes cannot share: evaluate it "
                f"with workers=1, not {workers}"
            )
        if any(isinstance(v, torch.Generator) for v in vars(module).values()):
            raise ValueError(
                f"policy '{name}' draws from a generator of its own{where} across waves, so its episodes would "
                f"depend on which process runs which wave: evaluate it with workers=1, not {workers}"
            )


def _remote_wave(
    job: Evaluation, payload: bytes, num_envs: int, device: str, w: int
) -> tuple[list[EpisodeRecord], int]:
    """Wave ``w`` of ``job`` in a worker process: the env built afresh, the policy unpickled from ``payload``."""
    env = _build_env(
        job.scenario,
        num_envs,
        seed=job.seed,
        device=device,
        overrides=job.overrides,
        transforms=job.transforms,
        name=job.policy_name,
    )
    policy = pickle.loads(payload)  # on the env's device already: prepare_evaluation built it there
    policy.eval()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return replace(job, env=env, policy=policy)._wave(w)


def prepare_evaluation(
    policy: Any,
    scenario: str | os.PathLike | Scenario,
    *,
    episodes: int = 1000,
    seed: int = 0,
    num_envs: int = 64,
    device: str = "cpu",
    overrides: dict[str, Any] | None = None,
    workers: int = 1,
) -> Evaluation:
    """Checks every input, builds the env and the policy, and runs nothing (see :func:`evaluate`).

    Raises:
        ValueError: On a bad ``episodes``, ``seed``, ``num_envs``, ``workers``, policy name, transforms or scenario
            value (:class:`~plume_rl.config.ConfigError` is a ``ValueError``), or with ``workers > 1`` a policy that
            holds an env or a generator of its own (``random``, ``infotaxis``, the DP experts).
        FileNotFoundError: If the scenario file or the policy path does not exist.
    """
    from plume_rl.policies.registry import PolicySpec, resolve_policy

    check("episodes", episodes, ge=1, integer=True)
    check("num_envs", num_envs, ge=1, integer=True)
    check("workers", workers, ge=1, integer=True)
    evaluation_seed(seed, 0)
    waves = -(-episodes // num_envs)
    evaluation_seed(seed, waves - 1)  # checks the wave count too
    overrides = dict(overrides or {})
    if isinstance(policy, PolicySpec):
        spec = policy
    elif isinstance(policy, str | os.PathLike):
        spec = resolve_policy(policy, seed=seed)
    elif isinstance(policy, TensorDictModuleBase):
        module = policy
        spec = PolicySpec(name=type(module).__name__, transforms={}, factory=lambda env: module)
    else:
        raise ValueError(f"policy must be a name, a path, a PolicySpec or a TensorDict module, got {policy!r}")
    env = _build_env(
        scenario,
        num_envs,
        seed=seed,
        device=device,
        overrides=overrides,
        transforms=dict(spec.transforms),
        name=spec.name,
    )
    module = spec.build(env)
    if workers > 1:
        _check_self_contained(module, spec.name, workers)
    source = scenario.name if isinstance(scenario, Scenario) else os.fspath(scenario)
    return Evaluation(
        policy_name=spec.name,
        env=env,
        policy=module,
        episodes=episodes,
        seed=seed,
        scenario_source=source,
        overrides=overrides,
        transforms=dict(spec.transforms),
        policy_source=None if spec.source is None else str(spec.source),
        scenario=scenario,
        workers=workers,
    )


def evaluate(
    policy: Any,
    scenario: str | os.PathLike | Scenario,
    *,
    episodes: int = 1000,
    seed: int = 0,
    num_envs: int = 64,
    device: str = "cpu",
    overrides: dict[str, Any] | None = None,
    progress: bool = False,
    workers: int = 1,
) -> EvaluationReport:
    """Evaluates a policy on fixed episodes (the protocol of Table I).

    The env is built with ``num_envs`` rows, no spare plumes and the policy's standard transforms. Wave ``w``
    reseeds it with :func:`evaluation_seed` ``(seed, w)``, fully resets it (stateful policies see ``is_init`` on
    every row) and steps it without automatic resets until every row is done; steps of finished rows are ignored.
    Episode ``w·B + row``; the first ``episodes`` are kept. The same ``scenario``, ``overrides``, ``seed`` and
    ``num_envs`` give every policy the same episodes, and the same report (wall time aside) when run again.

    Args:
        policy: A :class:`~plume_rl.policies.registry.PolicySpec`, a name or path for
            :func:`~plume_rl.policies.registry.resolve_policy` (``random`` is seeded with ``seed``), or a TensorDict
            module (run with the default transforms; its own state, e.g. a generator, is not reset between calls).
        scenario: A built-in scenario name, a YAML path or a :class:`~plume_rl.envs.Scenario`.
        episodes: Number of episodes (>= 1).
        seed: Evaluation seed, ``0 <= seed < 2**20``.
        num_envs: Parallel vehicles ``B``, a multiple of the scenario's ``vehicles_per_plume``.
        device: Torch device of the env and the policy.
        overrides: Scenario values to replace, e.g. ``{"max_steps": 200}``.
        progress: Print one line per wave on stderr.
        workers: Processes that run the waves (:mod:`plume_rl.evaluation.workers`): 1 runs them here; ``N > 1``
            in a kept pool of ``N`` one-thread processes, with the same records. The policy must then hold no env
            and no generator of its own.

    Returns:
        The report.
    """
    prepared = prepare_evaluation(
        policy,
        scenario,
        episodes=episodes,
        seed=seed,
        num_envs=num_envs,
        device=device,
        overrides=overrides,
        workers=workers,
    )
    return prepared.run(progress=progress)
