"""Data collection for every recipe: one process, N local processes or N Ray actors (``collector.workers``/``backend``).

* ``workers: 1``, ``backend: local`` (the default): TorchRL's :class:`~torchrl.collectors.Collector` steps the
  recipe's own batched env in the training process.
* ``workers: N > 1``, ``backend: local``: :class:`~torchrl.collectors.MultiSyncCollector` runs N processes, each
  with a batched env of ``env.num_envs`` vehicles built by :class:`WorkerEnv`; each yields
  ``frames_per_batch / N`` frames of every batch.
* ``backend: ray``: :class:`~torchrl.collectors.distributed.RayCollector` runs N Ray actors (one CPU each) on the
  Ray cluster the process is connected to, or on one it starts (``RAY_ADDRESS`` picks a cluster, as for
  ``ray.init``; a local instance declares at least N CPUs, so that N actors start on fewer cores).
* ``overlap: true`` (``backend: local``): :class:`OverlappedCollector` over a ``MultiSyncCollector`` of N (≥ 1)
  processes: the workers collect batch ``k + 1`` while the learner trains on batch ``k``, with the weights the
  learner had when batch ``k`` arrived (a policy lag of exactly one batch, whatever the machine's load).

Every worker's policy is a copy of the training policy; :meth:`update_policy_weights_` after the updates sends the
new weights and buffers to the workers: the networks and the exploration module's annealed noise scale alike.
Per-row state outside the tensordict (the DAgger labeller's expert) lives in each worker's copy. The workers' env
seeds are drawn from the training env's generator, which the checkpoint holds, so a resumed run draws new ones
(its workers start fresh episodes; the workers' own generators are not checkpointed).

:func:`merged_batches` turns the workers' ``[N, B, T]`` batches into the ``[N * B, T]`` batches a single collector
yields, with trajectory ids that stay distinct across workers (Ray's actors count theirs from 0 each).
"""

from __future__ import annotations

import copy
import dataclasses
import os
import sys
from collections.abc import Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import BaseCollector, Collector, MultiSyncCollector
from torchrl.envs import EnvBase, Transform

from plume_rl.config import check
from plume_rl.modules import make_primers
from plume_rl.training.blocks import seed_everything, training_env
from plume_rl.training.sections import COLLECTOR_BACKENDS

__all__ = ["OverlappedCollector", "WorkerEnv", "make_collector", "merged_batches"]

_TRAJ = ("collector", "traj_ids")


@dataclasses.dataclass(frozen=True)
class WorkerEnv:
    """A picklable recipe for one collector worker's env: the training env plus the networks' recurrent primers.

    Calling it builds what :func:`plume_rl.training.blocks.training_env` builds, then appends a fresh copy of each
    primer, so the worker's env carries the recurrent states exactly as the training env does. The collectors call
    it once in each worker's process, which it also seeds (``random``, numpy, torch: the exploration noise) with
    ``seed``, so that a run with workers is reproducible.

    Attributes:
        scenario: Scenario name or YAML path, or a tuple of them (a scenario mixture: domain randomisation).
        num_envs: Vehicles in the worker's batched env.
        seed: The worker env's seed (a training seed, below the evaluation seeds).
        device: Torch device.
        history: ``(o, a)`` pairs in the observation stack (MLP recipes).
        window: Steps of the detection window.
        extra_features: Optional observation features (:data:`~plume_rl.transforms.EXTRA_FEATURES`).
        privileged: Append :class:`~plume_rl.transforms.SourceOffset` (for an asymmetric critic).
        overrides: Scenario overrides of the training env.
        primers: The ``TensorDictPrimer`` transforms of the recurrent networks (:func:`plume_rl.modules.make_primers`).
    """

    scenario: str | tuple[str, ...]
    num_envs: int
    seed: int
    device: str = "cpu"
    history: int = 0
    window: int = 5
    extra_features: tuple[str, ...] = ()
    privileged: bool = False
    overrides: Mapping[str, Any] | None = None
    primers: tuple[Transform, ...] = ()

    def build(self) -> EnvBase:
        """The env itself, in this process, without the primers: the training process's own env."""
        return training_env(
            self.scenario,
            self.num_envs,
            seed=self.seed,
            device=self.device,
            history=self.history,
            window=self.window,
            extra_features=self.extra_features,
            privileged=self.privileged,
            overrides=self.overrides,
        )

    def with_primers(self, *modules: torch.nn.Module) -> WorkerEnv:
        """This recipe, with the recurrent primers of ``modules`` (:func:`plume_rl.modules.make_primers`)."""
        return dataclasses.replace(self, primers=tuple(make_primers(*modules)))

    def __call__(self) -> EnvBase:
        """Seeds this (worker) process and builds the worker's env, primers appended."""
        seed_everything(self.seed)
        env = self.build()
        for primer in self.primers:
            env.append_transform(primer.clone())
        return env


def make_collector(
    env: EnvBase,
    policy: torch.nn.Module,
    *,
    worker_env: WorkerEnv | None = None,
    workers: int = 1,
    backend: str = "local",
    generator: torch.Generator | None = None,
    frames_per_batch: int,
    total_frames: int,
    init_random_frames: int = 0,
    overlap: bool = False,
) -> BaseCollector | OverlappedCollector:
    """The recipe's collector: ``env`` in this process, or ``workers`` processes / Ray actors of ``worker_env``.

    Args:
        env: The training env (used as is by the single-process collector).
        policy: The collection policy (actor, critic trunk, exploration, ...).
        worker_env: The workers' env recipe; its ``seed`` is replaced by one drawn for each worker.
        workers: Collector processes (or Ray actors).
        backend: ``"local"`` (torch multiprocessing) or ``"ray"``.
        generator: Where the workers' env seeds are drawn from (the training env's, checkpointed).
        frames_per_batch: Frames per batch over all workers (a multiple of ``workers``).
        total_frames: Frames to collect (-1: until the caller stops).
        init_random_frames: Frames with random actions first (over all workers).
        overlap: Collect the next batch in worker processes while the caller trains on this one
            (:class:`OverlappedCollector`; ``backend: local`` only, even with one worker).

    Returns:
        A TorchRL collector, or an :class:`OverlappedCollector` around one; iterate it through
        :func:`merged_batches`.

    Raises:
        ValueError: On an unknown backend, ``workers < 1``, a ``frames_per_batch`` the workers cannot share,
            workers without a ``worker_env``, or ``overlap`` with the Ray backend.
    """
    if backend not in COLLECTOR_BACKENDS:
        raise ValueError(f"collector backend must be one of {COLLECTOR_BACKENDS}, got {backend!r}")
    check("collector workers", workers, ge=1, integer=True)
    if overlap and backend != "local":
        raise ValueError(f"collector overlap needs the local backend, got backend {backend!r}")
    if workers == 1 and backend == "local" and not overlap:
        return Collector(
            env,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            init_random_frames=init_random_frames,
        )
    if worker_env is None:
        raise ValueError("collector workers need a worker_env to build their envs")
    if frames_per_batch % workers:
        raise ValueError(f"frames_per_batch ({frames_per_batch}) must be a multiple of the workers ({workers})")
    seeds = torch.randint(0, 2**40, (workers,), generator=generator).tolist()
    fns = [dataclasses.replace(worker_env, seed=int(s)) for s in seeds]  # below 2**40: training seeds
    if backend == "local":
        # each worker runs on one thread; the learner keeps its threads, or with overlap the cores the workers leave
        learner_threads = torch.get_num_threads()
        threads = max(1, min(learner_threads, (os.cpu_count() or 1) - workers)) if overlap else learner_threads
        collector = MultiSyncCollector(
            fns,
            copy.deepcopy(policy) if overlap else policy,  # overlap: the workers' weights are not the learner's
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            init_random_frames=init_random_frames // workers,  # each worker counts its own
            num_threads=threads,
            cat_results="stack",
        )
        return OverlappedCollector(collector, policy, threads_after=learner_threads) if overlap else collector
    import ray
    from torchrl.collectors.distributed import RayCollector

    ray_init: dict[str, Any] = {"include_dashboard": False}
    if not ray.is_initialized() and not os.environ.get("RAY_ADDRESS"):  # a local instance of the collector's own:
        ray_init["num_cpus"] = max(os.cpu_count() or 1, workers)  # a CPU per actor, if need be more than the cores
    collector = RayCollector(
        fns,
        policy,
        collector_class=_RayWorker,
        frames_per_batch=frames_per_batch,
        total_frames=total_frames if total_frames >= 0 else sys.maxsize,  # 0.14.1 stops at once on -1 ("forever")
        init_random_frames=init_random_frames,  # RayCollector shares it among the actors
        num_collectors=workers,
        sync=True,
        remote_configs={"num_cpus": 1, "num_gpus": 0},
        ray_init_config=ray_init,
    )
    collector.update_policy_weights_()  # connects the weight sync before the first batch
    return collector


class OverlappedCollector:
    """A synchronous multi-process collector that collects the next batch while the caller trains on this one.

    Iterating it yields ``collector``'s batches. When batch ``k`` arrives it sends the policy's weights as they are
    then (the updates after batch ``k - 1``) to the workers and starts batch ``k + 1`` on a helper thread, which
    only waits for the workers' pipes; the caller's updates on batch ``k`` run meanwhile. So batch ``k + 1`` is always
    collected with the weights from one batch earlier than a plain collector would use: a fixed policy lag of one
    batch (the ``k``-th batch's updates reach batch ``k + 2``), the same on a busy machine as on a quiet one, where
    torchrl's asynchronous collectors lag by however far the workers ran ahead. The policy runs in the workers'
    processes only, so the process-wide modes the learner sets (``set_recurrent_mode``, exploration types) never
    reach it.

    The workers' policy is a copy whose weights (in shared memory, as torchrl keeps them) are written only at that
    point: a collector built on the learner's own policy would share its parameters with the workers, and they would
    see every update as it happens. :meth:`update_policy_weights_` does nothing: the iterator sends the weights where
    the workers wait for them, so the caller's call after its updates (as with a plain collector) cannot race them.

    Args:
        collector: A :class:`~torchrl.collectors.MultiSyncCollector` (its workers wait between batches) built on a
            copy of ``policy``.
        policy: The learner's policy, whose weights and buffers the workers get.
        threads_after: Torch threads of this process after :meth:`shutdown` (the learner runs on the cores the
            workers leave while they collect; what follows, e.g. the final evaluations, gets its threads back).
    """

    def __init__(self, collector: MultiSyncCollector, policy: torch.nn.Module, *, threads_after: int) -> None:
        self.collector, self.policy, self.threads_after = collector, policy, int(threads_after)
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="plume-rl-collector")

    def _send_weights(self) -> None:
        self.collector.update_policy_weights_(weights=TensorDict.from_module(self.policy))

    def __iter__(self) -> Iterator[TensorDictBase]:
        batches = iter(self.collector)
        self._send_weights()
        pending = self._thread.submit(next, batches, None)
        while (data := pending.result()) is not None:
            self._send_weights()  # the workers are idle: the weights of this moment
            pending = self._thread.submit(next, batches, None)
            yield data

    def update_policy_weights_(self) -> None:
        """Nothing: the weights go to the workers as the next batch starts (see the class docstring)."""

    def shutdown(self) -> None:
        """Shuts the workers and the helper thread down, and gives this process its threads back."""
        self.collector.shutdown()
        self._thread.shutdown(wait=False, cancel_futures=True)
        torch.set_num_threads(self.threads_after)


class _RayWorker(Collector):
    """The collector each Ray actor runs; a one-line repr, which Ray prints before every line the actor logs."""

    def __repr__(self) -> str:
        return "plume-rl collector"


def merged_batches(collector: BaseCollector) -> Iterator[TensorDictBase]:
    """Iterates ``collector``, merging the workers' ``[N, B, T]`` batches into ``[N * B, T]``.

    Trajectory ids (``("collector", "traj_ids")``) become ``id * N + worker``: distinct across workers, whichever
    way the collector counted them. A single collector's ``[B, T]`` batches pass through unchanged.
    """
    for data in collector:
        if data.ndim == 3:
            n = data.shape[0]
            worker = torch.arange(n, device=data.device).view(n, 1, 1)
            data.set(_TRAJ, data.get(_TRAJ) * n + worker)
            data = data.reshape(-1, data.shape[-1])
        yield data
