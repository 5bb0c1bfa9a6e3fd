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

__all__ = [
    "DISCOUNT_KEY",
    "MASK_KEY",
    "TRAJ_KEY",
    "TrajectoryIds",
    "episode_bounds",
    "pad_episodes",
    "make_replay_buffer",
    "n_step_transitions",
    "recompute_states",
    "sample_batch",
]

#: The discount of an n-step transition's bootstrap, ``γ^m`` for a window of ``m`` steps (:func:`n_step_transitions`).
DISCOUNT_KEY = "discount"

#: Real (True) vs padded (False) steps of a padded batch (``SliceSampler(pad_output=True)``, :func:`pad_episodes`).
MASK_KEY = ("collector", "mask")


def make_replay_buffer(
    capacity: int,
    batch_size: int | None,
    *,
    slice_len: int | None = None,
    device: torch.device | str = "cpu",
    pad: bool = False,
) -> TensorDictReplayBuffer:
    """A replay buffer of transitions (``slice_len=None``) or of sequence slices.

    Args:
        capacity: Transitions kept (oldest overwritten first).
        batch_size: Transitions per sample; with ``slice_len``, ``batch_size`` slices of ``slice_len`` steps, i.e.
            ``batch_size · slice_len`` transitions, flat, each slice inside one trajectory (shorter episodes give
            shorter slices). ``None``: give the size to every ``sample(n)`` call (``n`` transitions).
        slice_len: Slice length for recurrent training.
        device: Storage device.
        pad: With ``slice_len``: every slice is ``slice_len`` steps, a short one padded by repeating its last step,
            and ``("collector", "mask")`` marks the real steps, so a sample reshapes to ``[n, slice_len]``.

    Returns:
        The buffer.

    Raises:
        ValueError: On a non-positive size.
    """
    sizes = {"capacity": capacity, "batch_size": batch_size or 1, "slice_len": 1 if slice_len is None else slice_len}
    for name, v in sizes.items():
        if v < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    storage = LazyTensorStorage(capacity, device=device)
    if slice_len is None:
        return TensorDictReplayBuffer(storage=storage, sampler=RandomSampler(), batch_size=batch_size)
    # cache_values: the trajectory bounds are found once per write, not once per sample (every extend clears them)
    sampler = SliceSampler(
        slice_len=slice_len, traj_key=TRAJ_KEY, strict_length=False, pad_output=pad, cache_values=True
    )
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


def episode_bounds(ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Starts and lengths of the runs of equal ids in a flat ``[N]`` id tensor (episodes stored contiguously)."""
    change = torch.ones_like(ids, dtype=torch.bool)
    change[1:] = ids[1:] != ids[:-1]
    starts = torch.nonzero(change).flatten()
    lengths = torch.diff(starts, append=torch.tensor([ids.numel()], device=ids.device))
    return starts, lengths


@torch.no_grad()
def recompute_states(data: TensorDictBase, *modules: torch.nn.Module, traj_key: str = TRAJ_KEY) -> TensorDictBase:
    """Rewrites the recurrent states stored in ``data`` as ``modules`` would have carried them, step by step.

    Demonstrations come without the learner's recurrent states (the expert has none); slices that start inside an
    episode need the state at their first step. This steps ``modules`` (recurrent modules reading ``is_init`` and
    their state, writing ``("next", state)``, in sequential mode) along every episode of the flat, episode-contiguous
    ``data`` ``[N]`` at once and writes each step's input state and ``("next", ...)`` output state in place.

    Args:
        data: Flat transitions, episodes contiguous, with ``traj_key``, ``is_init`` and the state entries.
        *modules: The recurrent modules (e.g. the actor and the critic's trunk), run in this order.
        traj_key: The trajectory-id entry.

    Returns:
        ``data``.
    """
    from torchrl.modules import LSTMModule

    state_keys = []
    for module in modules:
        for sub in module.modules():
            if isinstance(sub, LSTMModule):
                state_keys += list(sub.in_keys[1:3])
    starts, lengths = episode_bounds(data.get(traj_key))
    carried = {
        k: torch.zeros((starts.numel(), *data.get(k).shape[1:]), dtype=data.get(k).dtype, device=data.get(k).device)
        for k in state_keys
    }
    for t in range(int(lengths.max()) if lengths.numel() else 0):
        rows = torch.nonzero(lengths > t).flatten()
        idx = starts[rows] + t
        td = data[idx].clone()
        td.set("is_init", torch.full_like(td.get("is_init"), t == 0))
        for k in state_keys:
            td.set(k, carried[k][rows])
        for module in modules:
            module(td)
        for k in state_keys:
            nk = ("next", *k) if isinstance(k, tuple) else ("next", k)
            data.get(k)[idx] = carried[k][rows]
            carried[k][rows] = td.get(nk)
            data.get(nk)[idx] = td.get(nk)
    return data


def pad_episodes(data: TensorDictBase, traj_key: str = TRAJ_KEY) -> TensorDictBase:
    """The episodes of flat, episode-contiguous ``data`` ``[N]`` as one padded ``[E, T_max]`` TensorDict.

    Padding repeats each episode's last step; :data:`MASK_KEY` marks the real steps. Index the first dimension to
    draw whole episodes (e.g. for behaviour cloning from each episode's start).
    """
    starts, lengths = episode_bounds(data.get(traj_key))
    steps = torch.arange(int(lengths.max()), device=lengths.device)
    offset = torch.minimum(steps.unsqueeze(0), (lengths - 1).unsqueeze(1))
    out = data[starts.unsqueeze(1) + offset]
    out.set(MASK_KEY, steps.unsqueeze(0) < lengths.unsqueeze(1))
    return out


def sample_batch(rb: TensorDictReplayBuffer, n: int, slice_len: int | None = None) -> TensorDictBase:
    """``n`` transitions ``[n]``, or ``n`` padded slices ``[n, slice_len]`` from a ``pad=True`` slice buffer.

    :data:`MASK_KEY` is always there for slices (the sampler leaves it out when no slice needed padding), so that
    batches from several buffers concatenate. Slices from a buffer of :func:`make_replay_buffer` come through
    :func:`_sample_slices`: ``rb.sample``'s batch to the bit, gathered once (faster: docs/training.md).
    """
    if slice_len is None:
        return rb.sample(n)
    if _plain_slices(rb, slice_len):
        return _sample_slices(rb, n, slice_len)
    batch = rb.sample(n * slice_len)
    if MASK_KEY not in batch.keys(True, True):
        batch.set(MASK_KEY, torch.ones(batch.shape[0], dtype=torch.bool, device=batch.device))
    return batch.reshape(n, slice_len)


def _plain_slices(rb: TensorDictReplayBuffer, slice_len: int) -> bool:
    """Whether ``rb`` samples as :func:`make_replay_buffer` set it up (``pad=True``), nothing added on top."""
    sampler = rb.sampler
    return (
        type(sampler) is SliceSampler
        and sampler.slice_len == slice_len
        and sampler.traj_key == TRAJ_KEY
        and sampler.pad_output
        and not sampler.strict_length
        and not any(sampler.span)
        and sampler.truncated_key == ("next", "truncated")
        and sampler.init_key == "is_init"
        and type(rb.storage) is LazyTensorStorage
        and rb.storage.ndim == 1
        and (rb._transform is None or not len(rb._transform))
        and getattr(rb, "_sample_unit", None) is None
        and not getattr(rb, "_prefetch", None)
        and not getattr(rb._writer, "tracks_generations", False)
    )


@torch.no_grad()
def _sample_slices(rb: TensorDictReplayBuffer, n: int, slice_len: int) -> TensorDictBase:
    """``rb.sample(n * slice_len)`` of a :func:`make_replay_buffer` slice buffer, as :func:`sample_batch` gives it.

    TorchRL's path gathers every entry of the sampled rows twice (once inside the :class:`SliceSampler`, for the
    three flags it reads; once for the batch), each time through a tensordict slice of the whole storage. Here the
    sampler's own trajectory bounds (cached per write) and random draws (its generator, in its order: a trajectory
    per slice, then a start in it) give the same rows, gathered once, leaf by leaf, straight into ``[n,
    slice_len]``. The entries the sampler adds are set as it sets them: ``("next", "truncated")`` at each slice's
    last real step; ``("next", "done")`` or-ed with it (``("next", "terminated")`` false where none is stored);
    ``is_init`` at each slice's first step, or-ed with the stored one (if any); ``index`` (``[n, slice_len, 1]``);
    :data:`MASK_KEY`, which marks the real steps when some stored trajectory is shorter than a slice (every slice is
    then padded to ``slice_len`` by repeating its last real step), and is all true otherwise.
    ``tests/test_training_replay.py`` checks every entry, and the generator's state, against ``rb.sample``, with the
    buffer wrapped around and not. (``_get_stop_and_length`` and ``_rng`` are the sampler's private attributes of
    the pinned torchrl 0.14.1: a change there fails that test.)
    """
    sampler, storage = rb.sampler, rb.storage
    start_idx, _, lengths = sampler._get_stop_and_length(storage)  # cached until the next write
    rng = sampler._rng
    traj = torch.randint(lengths.shape[0], (n,), device=lengths.device, generator=rng)
    short = bool((lengths < slice_len).any())  # then every slice is padded, as the sampler does
    seq = lengths[traj].clamp_max(slice_len) if short else slice_len
    span = lengths[traj] - seq + 1  # the starts a slice of its length can take
    rel = (torch.rand(n, device=lengths.device, generator=rng) * span).floor().to(start_idx.dtype)
    starts = start_idx[traj, 0] + rel
    steps = torch.arange(slice_len, device=starts.device, dtype=starts.dtype)
    index = starts.unsqueeze(1) + steps
    last_real = (seq - 1) if short else torch.full_like(starts, slice_len - 1)
    if short:
        real = steps.unsqueeze(0) < seq.unsqueeze(1)
        index = torch.where(real, index, (starts + last_real.clamp(min=0)).unsqueeze(1))
    index = index.reshape(-1) % storage.shape[0]
    shape = (n, slice_len)
    data = storage._storage.apply(
        lambda leaf: leaf.index_select(0, index).view(*shape, *leaf.shape[1:]), batch_size=shape
    )
    truncated = torch.zeros(*shape, 1, dtype=torch.bool, device=index.device)
    truncated[torch.arange(n, device=index.device), last_real.clamp(min=0)] = True
    data.set(("next", "truncated"), truncated)
    done = data.get(("next", "done"), None)
    data.set(("next", "done"), truncated.clone() if done is None else done | truncated)
    if data.get(("next", "terminated"), None) is None:
        data.set(("next", "terminated"), torch.zeros_like(truncated))
    stored_init = data.get("is_init", None)
    if stored_init is not None:  # (without one, the sampler adds none)
        is_init = torch.zeros_like(stored_init)
        is_init[:, 0] = True
        data.set("is_init", is_init | stored_init)
    data.set(MASK_KEY, real if short else torch.ones(shape, dtype=torch.bool, device=index.device))
    data.set("index", index.view(*shape, 1))
    return data


@torch.no_grad()
def n_step_transitions(data: TensorDictBase, n_steps: int, gamma: float) -> TensorDictBase:
    """One-step transitions ``[..., T]`` (time last) rewritten as n-step transitions (Sutton 1988; D4PG, R2D2).

    Step ``t``'s window runs over ``m ≤ n_steps`` steps: it stops after the step where ``("next", "done")`` is set,
    before the trajectory id (:data:`TRAJ_KEY`, where present) changes, and at the end of the time dimension. Then
    ``("next", "reward")`` is ``Σ_{k<m} γ^k r_{t+k}``, every other ``next`` entry (observations, ``terminated``,
    ``truncated``, ``done``) is that of step ``t + m − 1``, and :data:`DISCOUNT_KEY` holds ``γ^m``, the discount of
    the bootstrap: the TD target is ``reward + discount · (1 − terminated) · Q'(next)``. A window cut by the end of
    the data is shorter, not wrong: its target is an unbiased ``m``-step one. A truncated episode bootstraps from
    its last observation, as a one-step transition does.

    Args:
        data: Transitions with ``("next", "reward")`` and ``("next", "done")``; the last dimension is time, one
            trajectory after another along it (a collector's ``[B, T]`` batch, or flat episodes ``[N]``).
        n_steps: Window length ``n >= 1``; 1 returns a copy with :data:`DISCOUNT_KEY` = ``γ``.
        gamma: Discount ``γ``.

    Returns:
        A new TensorDict shaped like ``data``.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    if data.ndim < 1:
        raise ValueError("n_step_transitions needs a time dimension")
    flat = data.reshape(-1, data.shape[-1])
    rows, steps = flat.shape
    nxt = flat.get("next")
    reward = nxt.get("reward")
    done = nxt.get("done").reshape(rows, steps)
    traj = flat.get(TRAJ_KEY, None)
    traj = None if traj is None else traj.reshape(rows, steps)
    t = torch.arange(steps, device=reward.device).expand(rows, steps)
    r_idx = torch.arange(rows, device=reward.device).unsqueeze(1).expand(rows, steps)
    ret = torch.zeros_like(reward)
    discount = torch.ones_like(reward)
    last = t.clone()
    alive = torch.ones(rows, steps, dtype=torch.bool, device=reward.device)
    for k in range(n_steps):
        idx = (t + k).clamp_max(steps - 1)
        alive = alive & (t + k < steps)
        if traj is not None:
            alive = alive & (traj[r_idx, idx] == traj)
        ret = ret + torch.where(alive.unsqueeze(-1), reward[r_idx, idx] * gamma**k, 0.0)
        discount = torch.where(alive.unsqueeze(-1), gamma ** (k + 1), discount)
        last = torch.where(alive, idx, last)
        alive = alive & ~done[r_idx, idx]
    out = flat.clone()
    out.set("next", nxt[r_idx, last])
    out.set(("next", "reward"), ret)
    out.set(DISCOUNT_KEY, discount)
    return out.reshape(data.shape)
