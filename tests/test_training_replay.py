"""Replay buffers of the recipes: transitions or slices, and run-wide unique trajectory ids across collectors."""

import pytest
import torch
from tensordict import TensorDict

from plume_rl.training.replay import (
    DISCOUNT_KEY,
    MASK_KEY,
    TRAJ_KEY,
    TrajectoryIds,
    _plain_slices,
    make_replay_buffer,
    n_step_transitions,
    sample_batch,
)


def _episodes(ids_and_lengths, key=TRAJ_KEY):
    ids = torch.cat([torch.full((n,), i) for i, n in ids_and_lengths])
    step = torch.cat([torch.arange(n) for _, n in ids_and_lengths])
    return TensorDict({key: ids, "step": step, "obs": torch.randn(len(ids), 3)}, batch_size=[len(ids)])


def test_transition_buffer_samples_transitions():
    rb = make_replay_buffer(100, 16)
    rb.extend(_episodes([(0, 30), (1, 30)]))
    s = rb.sample()
    assert s.batch_size == torch.Size([16]) and len(rb) == 60


def test_slice_buffer_keeps_slices_inside_one_trajectory():
    torch.manual_seed(0)
    rb = make_replay_buffer(1000, 8, slice_len=10)
    # expert episodes (negative ids) next to online ones (ids from 0), some shorter than a slice
    rb.extend(_episodes([(-1, 25), (-2, 6), (0, 40), (1, 3), (2, 30)]))
    for _ in range(20):
        s = rb.sample()
        assert s.numel() <= 80
        ids, steps = s[TRAJ_KEY], s["step"]
        # consecutive entries of one slice: same id, consecutive steps; a new slice starts where either breaks
        starts = torch.ones_like(ids, dtype=torch.bool)
        starts[1:] = (ids[1:] != ids[:-1]) | (steps[1:] != steps[:-1] + 1)
        lengths = torch.diff(torch.cat([starts.nonzero().flatten(), torch.tensor([len(ids)])]))
        assert (lengths <= 10).all()


def test_trajectory_ids_stay_unique_across_collectors():
    ids = TrajectoryIds()
    first = TensorDict({("collector", "traj_ids"): torch.tensor([0, 0, 1, 2, 2])}, batch_size=[5])
    assert ids.assign(first)[TRAJ_KEY].tolist() == [0, 0, 1, 2, 2]
    state = ids.state_dict()
    resumed = TrajectoryIds()
    resumed.load_state_dict(state)
    resumed.resume()  # a new collector counts from 0 again
    second = TensorDict({("collector", "traj_ids"): torch.tensor([0, 1, 1])}, batch_size=[3])
    assert resumed.assign(second)[TRAJ_KEY].tolist() == [3, 4, 4]
    assert resumed.state_dict() == {"offset": 3, "max_id": 4}


def test_bad_sizes():
    with pytest.raises(ValueError, match="capacity"):
        make_replay_buffer(0, 4)
    with pytest.raises(ValueError, match="slice_len"):
        make_replay_buffer(10, 4, slice_len=0)


def test_padded_slices_reshape_and_mask_the_short_episodes():
    rb = make_replay_buffer(100, None, slice_len=8, pad=True)
    rb.extend(_episodes([(0, 3), (1, 20)]))
    batch = rb.sample(64).reshape(-1, 8)
    mask = batch.get(MASK_KEY)
    ids = batch.get(TRAJ_KEY)
    assert (ids == ids[:, :1]).all()  # a slice never joins two episodes
    short = ids[:, 0] == 0
    assert (mask[short].sum(1) == 3).all() and mask[~short].all()  # the 3-step episode's slices are padded


def test_cached_trajectory_bounds_sample_what_the_uncached_sampler_samples(monkeypatch):
    # the recipes' slice sampler finds the trajectory bounds once per write (cache_values); its samples must be
    # those of a sampler that finds them on every call, also once the buffer wraps around and overwrites
    import torchrl.data.replay_buffers.samplers as samplers

    cached = make_replay_buffer(60, None, slice_len=8, pad=True)
    real = samplers.SliceSampler

    def uncached(*args, **kwargs):
        return real(*args, **{**kwargs, "cache_values": False})

    monkeypatch.setattr("plume_rl.training.replay.SliceSampler", uncached)
    reference = make_replay_buffer(60, None, slice_len=8, pad=True)
    assert cached._sampler.cache_values and not reference._sampler.cache_values
    for chunk in ([(0, 5), (1, 12)], [(2, 20)], [(3, 9), (4, 30)]):  # the third write wraps past 60 rows
        data = _episodes(chunk)
        cached.extend(data.clone())
        reference.extend(data.clone())
        for s in range(4):
            torch.manual_seed(s)
            a = cached.sample(32)
            torch.manual_seed(s)
            b = reference.sample(32)
            assert (a == b).all()


def _flagged(ids_and_lengths):
    """Episodes with the flags a collector writes: ``is_init`` at each start, ``next`` done / terminated at each end."""
    data = _episodes(ids_and_lengths)
    first = torch.ones_like(data["step"], dtype=torch.bool)
    first[1:] = data[TRAJ_KEY][1:] != data[TRAJ_KEY][:-1]
    last = torch.roll(first, -1)
    data.set("is_init", first.unsqueeze(-1))
    data.set(("next", "done"), last.unsqueeze(-1))
    data.set(("next", "terminated"), (last & (data[TRAJ_KEY] % 2 == 0)).unsqueeze(-1))
    data.set(("next", "truncated"), (last & (data[TRAJ_KEY] % 2 == 1)).unsqueeze(-1))
    return data


@pytest.mark.parametrize("flags", [True, False])
@pytest.mark.parametrize(
    "writes",
    [
        [[(0, 30), (1, 12), (2, 9)]],  # every trajectory at least a slice long: no padding, no mask from the sampler
        [[(0, 5), (1, 12)], [(2, 20)], [(3, 3), (4, 30)]],  # short ones; the third write wraps past 60 rows
        [[(0, 70)], [(1, 25)]],  # a trajectory longer than the buffer, then a wrap that cuts it
    ],
)
def test_sampled_slices_are_torchrls_to_the_bit(writes, flags):
    # sample_batch gathers the slices itself (plume_rl.training.replay._sample_slices): every entry, the flags the
    # sampler sets, the mask, the index and the generator's state afterwards must be rb.sample's
    rb = make_replay_buffer(60, None, slice_len=8, pad=True)
    for chunk in writes:
        rb.extend(_flagged(chunk) if flags else _episodes(chunk))
        assert _plain_slices(rb, 8)  # the fast path, not rb.sample itself
        for s in range(3):
            torch.manual_seed(s)
            ref = rb.sample(24 * 8)
            ref_rng = torch.get_rng_state()
            torch.manual_seed(s)
            fast = sample_batch(rb, 24, 8)
            assert torch.equal(torch.get_rng_state(), ref_rng)
            if MASK_KEY not in ref.keys(True, True):  # sample_batch always carries one
                ref.set(MASK_KEY, torch.ones(ref.shape[0], dtype=torch.bool))
            ref = ref.reshape(24, 8)
            assert set(fast.keys(True, True)) == set(ref.keys(True, True))
            for key in ref.keys(True, True):
                assert fast[key].dtype == ref[key].dtype and torch.equal(fast[key], ref[key]), key


def _reference_n_step(data, n, gamma):
    """Plain loops over every step of every row: the window, its return, its last step and its discount."""
    rows, steps = data.shape
    out = []
    for b in range(rows):
        for t in range(steps):
            ret, m = 0.0, 0
            for k in range(n):
                s = t + k
                if s >= steps or data[TRAJ_KEY][b, s] != data[TRAJ_KEY][b, t]:
                    break
                ret += gamma**k * float(data["next", "reward"][b, s])
                m = k + 1
                if data["next", "done"][b, s]:
                    break
            out.append((ret, t + m - 1, gamma**m))
    return out


def test_n_step_transitions_match_a_plain_reference():
    g = torch.Generator().manual_seed(0)
    rows, steps, n, gamma = 3, 17, 4, 0.9
    done = torch.rand(rows, steps, 1, generator=g) < 0.15
    terminated = done & (torch.rand(rows, steps, 1, generator=g) < 0.5)  # the rest of the ends are truncations
    traj = torch.cumsum(done.squeeze(-1).long(), -1).roll(1, -1)  # a new id after each end
    traj[:, 0] = 0
    traj[1, 9:] += 100  # row 1: an id change without a done (a split episode) also ends the window
    traj[2] = 7  # row 2: one id throughout, so only the done flags end its windows
    obs = torch.randn(rows, steps, 2, generator=g)
    data = TensorDict(
        {
            "obs": obs,
            TRAJ_KEY: traj,
            "next": {
                "obs": torch.randn(rows, steps, 2, generator=g),
                "reward": torch.randn(rows, steps, 1, generator=g),
                "done": done,
                "terminated": terminated,
            },
        },
        batch_size=[rows, steps],
    )
    out = n_step_transitions(data, n, gamma)
    ref = _reference_n_step(data, n, gamma)
    assert out.batch_size == data.batch_size
    for i, (ret, last, disc) in enumerate(ref):
        b, t = divmod(i, steps)
        assert float(out["next", "reward"][b, t]) == pytest.approx(ret, abs=1e-5)
        assert float(out[DISCOUNT_KEY][b, t]) == pytest.approx(disc)
        assert torch.equal(out["next", "obs"][b, t], data["next", "obs"][b, last])
        assert bool(out["next", "terminated"][b, t]) == bool(data["next", "terminated"][b, last])
    assert torch.equal(out["obs"], obs)  # the step's own entries stay
    # n = 1 is the one-step transition with discount gamma
    one = n_step_transitions(data, 1, gamma)
    assert torch.equal(one["next", "reward"], data["next", "reward"])
    assert torch.equal(one["next", "obs"], data["next", "obs"])
    assert torch.allclose(one[DISCOUNT_KEY], torch.full((rows, steps, 1), gamma))
    # flat episodes [N] (the demonstrations) are one row
    flat = n_step_transitions(data[0], n, gamma)
    torch.testing.assert_close(flat["next", "reward"], out["next", "reward"][0])
    with pytest.raises(ValueError, match="n_steps"):
        n_step_transitions(data, 0, gamma)
