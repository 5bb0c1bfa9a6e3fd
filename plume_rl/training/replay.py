"""Replay buffers of the off-policy recipes: transitions for the MLP DDPG, sequence slices for the recurrent one.

Every transition carries a trajectory id under :data:`TRAJ_KEY` (``"episode"``, int64, one per transition).
Expert demonstrations use negative ids (:mod:`plume_rl.demos`). Online data takes the collector's
``("collector", "traj_ids")``, which restart at 0 for every new collector, e.g. after a resume, shifted by a
:class:`TrajectoryIds` offset. So ids stay unique over a whole run, and a :class:`~torchrl.data.SliceSampler` never
joins two episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, RandomSampler, SliceSampler, TensorDictReplayBuffer

from plume_rl.demos import TRAJ_KEY

__all__ = ["TRAJ_KEY", "TrajectoryIds", "make_replay_buffer", "prioritized_replay_available"]


def prioritized_replay_available() -> bool:
    """Whether torchrl's compiled extension (segment trees, needed by prioritized replay) loads with this torch."""
    try:
        import torchrl._torchrl  # noqa: F401
    except ImportError:
        return False
    return True


def make_replay_buffer(
    capacity: int,
    batch_size: int | None,
    *,
    slice_len: int | None = None,
    prioritized: bool = False,
    alpha: float = 0.6,
    beta: float = 0.4,
    device: torch.device | str = "cpu",
) -> TensorDictReplayBuffer:
    """A replay buffer of transitions (``slice_len=None``) or of sequence slices.

    Args:
        capacity: Transitions kept (oldest overwritten first).
        batch_size: Transitions per sample; with ``slice_len``, ``batch_size`` slices of ``slice_len`` steps, i.e.
            ``batch_size · slice_len`` transitions, flat, each slice inside one trajectory (shorter episodes give
            shorter slices). ``None``: give the size to every ``sample(n)`` call (``n`` transitions).
        slice_len: Slice length for recurrent training.
        prioritized: Prioritized replay (Schaul et al. 2016).
        alpha: Priority exponent.
        beta: Importance-weight exponent.
        device: Storage device.

    Returns:
        The buffer.

    Raises:
        ValueError: On a non-positive size.
        RuntimeError: If ``prioritized`` and torchrl's extension does not load (torch 2.13.0; use torch 2.14.x).
    """
    sizes = {"capacity": capacity, "batch_size": batch_size or 1, "slice_len": 1 if slice_len is None else slice_len}
    for name, v in sizes.items():
        if v < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    if prioritized and not prioritized_replay_available():
        raise RuntimeError(
            "prioritized replay needs torchrl's compiled extension, which does not load with torch "
            f"{torch.__version__} (it does with torch 2.14.x); set replay.prioritized=false"
        )
    storage = LazyTensorStorage(capacity, device=device)
    if slice_len is None:
        if prioritized:
            from torchrl.data import PrioritizedSampler

            sampler = PrioritizedSampler(capacity, alpha=alpha, beta=beta)
        else:
            sampler = RandomSampler()
        return TensorDictReplayBuffer(storage=storage, sampler=sampler, batch_size=batch_size)
    kw = dict(slice_len=slice_len, traj_key=TRAJ_KEY, strict_length=False)
    if prioritized:
        from torchrl.data import PrioritizedSliceSampler

        sampler = PrioritizedSliceSampler(capacity, alpha=alpha, beta=beta, **kw)
    else:
        sampler = SliceSampler(**kw)
    return TensorDictReplayBuffer(
        storage=storage, sampler=sampler, batch_size=None if batch_size is None else batch_size * slice_len
    )


@dataclass
class TrajectoryIds:
    """Run-wide unique trajectory ids for online data.

    ``assign(batch)`` writes :data:`TRAJ_KEY` = ``("collector", "traj_ids")`` + :attr:`offset`. Keep
    :meth:`state_dict` in the checkpoint; on resume, :meth:`resume` moves the offset past every id used so far, since
    the new collector counts from 0 again.

    Attributes:
        offset: Added to the collector's ids.
        max_id: Largest id assigned so far (-1 before any).
    """

    offset: int = 0
    max_id: int = -1

    def assign(self, batch: TensorDictBase) -> TensorDictBase:
        """Writes the run-wide ids into ``batch`` (in place) and returns it."""
        ids = batch.get(("collector", "traj_ids")).long() + self.offset
        batch.set(TRAJ_KEY, ids)
        if ids.numel():
            self.max_id = max(self.max_id, int(ids.max()))
        return batch

    def resume(self) -> None:
        """Starts a new collector's ids after every id assigned so far."""
        self.offset = self.max_id + 1

    def state_dict(self) -> dict[str, int]:
        """The counters, for the checkpoint."""
        return {"offset": self.offset, "max_id": self.max_id}

    def load_state_dict(self, state: dict[str, int]) -> None:
        """Restores the counters from :meth:`state_dict`."""
        self.offset, self.max_id = int(state["offset"]), int(state["max_id"])
