"""The env contract: specs, partial resets, determinism, batch independence, outcomes and rewards."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

import plume_rl
from plume_rl.policies import RandomHeadingPolicy, UpflowPolicy
from plume_rl.transforms import standard_transforms

# A deterministic, cheap plume: uniform flow along +x, no filament noise, no flow noise.
STILL = dict(
    flow={"kind": "uniform", "speed": 1.0, "direction_deg": [0.0, 0.0]},
    plume={"dispersion": 0.0, "spin_up": 40.0, "max_age": 60.0},
)


def fixed(source=(50.0, 50.0), downstream=10.0, crosswind=0.0, **kw):
    """Overrides that pin the source and the start (start = source + (downstream, crosswind) in uniform +x flow)."""
    over = dict(STILL)
    over["source"] = {"x": [source[0], source[0]], "y": [source[1], source[1]]}
    over["start"] = {
        "downstream": [downstream, downstream],
        "crosswind": [crosswind, crosswind],
        "margin": 0.0,
    }
    over.update(kw)
    return over


def act(env, heading: float) -> TensorDict:
    return TensorDict({"action": torch.full((env.batch_size[0], 1), heading)}, batch_size=env.batch_size)


@pytest.mark.parametrize("k", [1, 2], ids=["K1", "K2"])
@pytest.mark.parametrize("scenario", ["paper", "steady", "meander"])
def test_check_env_specs_base(scenario, k):
    env = plume_rl.make_env(scenario, 4, seed=0, vehicles_per_plume=k, plume={"spin_up": 20.0})
    check_env_specs(env, seed=0)


@pytest.mark.parametrize(
    "kw",
    [dict(), dict(history=3), dict(normalize=False), dict(history=1, window=2)],
    ids=["std", "hist3", "raw", "h1w2"],
)
def test_check_env_specs_transforms(kw):
    env = standard_transforms(plume_rl.make_env("paper", 4, seed=0, plume={"spin_up": 20.0}), **kw)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert td["observation"].shape == (4, 9)
    if kw.get("history"):
        assert td["history"].shape == (4, kw["history"] * 10)
        assert (td["history"] == 0).all()


def test_make_env_transforms_flag_and_errors():
    env = plume_rl.make_env("steady", 2, seed=0, transforms=True, plume={"spin_up": 10.0})
    assert "observation" in env.reset().keys()
    with pytest.raises(ValueError, match="multiple of vehicles_per_plume"):
        plume_rl.make_env("paper", 3, vehicles_per_plume=2)


def test_terminated_is_not_truncated_and_outcomes_are_valid():
    env = plume_rl.make_env("paper", 8, seed=1, max_steps=40, plume={"spin_up": 30.0})
    ro = env.rollout(100, RandomHeadingPolicy(seed=0), break_when_any_done=False)
    term, trunc = ro["next", "terminated"], ro["next", "truncated"]
    assert not (term & trunc).any()
    assert (ro["next", "done"] == (term | trunc)).all()
    outcome = ro["next", "outcome"]
    assert ((outcome > 0) == ro["next", "done"]).all()
    assert (outcome[trunc] == 4).all()
    assert trunc.any()  # some random walks reach the 40-step limit
    assert set(outcome[term].tolist()) <= {1, 2, 3}


def test_found_gives_bonus_and_terminates():
    env = plume_rl.make_env("steady", 2, seed=0, **fixed(downstream=1.0))
    td = env.reset()
    assert torch.allclose(td["position"], torch.tensor([[51.0, 50.0]] * 2))
    assert torch.allclose(td["truth", "source"], torch.tensor([[50.0, 50.0]] * 2))
    out = env.step(td.update(act(env, math.pi)))["next"]
    assert out["reward"].flatten().tolist() == [100.0, 100.0]
    assert out["terminated"].all() and not out["truncated"].any()
    assert out["outcome"].flatten().tolist() == [1, 1]


def test_found_when_passing_through_the_source_within_a_step():
    # 1.5 m/s vehicle passes within 0.5 m of the source between two samples 1.5 m apart, never ending a step inside
    # a 0.6 m radius: the segment test still finds it.
    env = plume_rl.make_env("steady", 1, seed=0, vehicle_speed=1.5, success_radius=0.6, **fixed(downstream=0.75))
    td = env.reset()
    out = env.step(td.update(act(env, math.pi)))["next"]
    assert out["outcome"].item() == 1


def test_leaving_the_region_is_out():
    env = plume_rl.make_env("steady", 1, seed=0, **fixed(source=(90.0, 50.0), downstream=8.0))
    td = env.reset()
    rewards = []
    for _ in range(3):
        td = env.step(td.update(act(env, 0.0)))
        rewards.append(td["next", "reward"].item())
        td = td["next"]
    assert rewards[-1] == -100.0 and td["outcome"].item() == 3 and td["terminated"].item()
    assert all(r in (0.0, 1.0) for r in rewards[:-1])


def test_lost_after_timeout_without_detection():
    # Start 30 m crosswind of a straight plume and drive along it: never a detection, lost after 3 s.
    env = plume_rl.make_env("steady", 1, seed=0, lost_after=3.0, **fixed(downstream=20.0, crosswind=30.0))
    td = env.reset()
    assert td["detection"].item() == 0.0
    seen = []
    for _ in range(3):
        td = env.step(td.update(act(env, math.pi)))
        seen.append((td["next", "reward"].item(), td["next", "outcome"].item()))
        td = td["next"]
    assert seen == [(0.0, 0), (0.0, 0), (-100.0, 2)]


def test_detection_reward_on_the_plume_and_timeout_truncation():
    env = plume_rl.make_env("steady", 1, seed=0, max_steps=5, lost_after=100.0, **fixed(downstream=30.0))
    td = env.reset()
    assert td["detection"].item() == 1.0  # on the centre line of a straight plume
    rewards, flags = [], []
    for _ in range(5):
        td = env.step(td.update(act(env, math.pi / 2 * 0.0 + math.pi)))  # upflow along the centre line
        rewards.append(td["next", "reward"].item())
        flags.append((td["next", "terminated"].item(), td["next", "truncated"].item()))
        td = td["next"]
    assert rewards == [1.0] * 5
    assert flags[:4] == [(False, False)] * 4 and flags[4] == (False, True)
    assert td["outcome"].item() == 4


def test_same_seed_same_rollout():
    def run(seed):
        env = standard_transforms(plume_rl.make_env("paper", 4, seed=seed, plume={"spin_up": 30.0}))
        return env.rollout(60, RandomHeadingPolicy(seed=3), break_when_any_done=False)

    a, b, c = run(7), run(7), run(8)
    for key in [("next", "observation"), ("next", "position"), ("next", "reward"), ("next", "concentration")]:
        assert torch.equal(a[key], b[key]), key
    assert not torch.equal(a["next", "position"], c["next", "position"])


def test_batch_row_equals_the_same_episode_run_alone():
    # Three different plumes and starts in one batch; each row is then rerun alone with its source and start pinned.
    # The physics is deterministic here (no random walk, uniform flow), so the readings must agree exactly.
    over = dict(STILL, lost_after=500.0)
    env = plume_rl.make_env("steady", 3, seed=5, spare_plumes=0, **over)
    td = env.reset()
    src, start = td["truth", "source"].clone(), td["position"].clone()
    ro = env.rollout(30, UpflowPolicy(), tensordict=td, auto_reset=False, break_when_any_done=False)
    for i in range(3):
        d = (start[i] - src[i]).tolist()
        alone = plume_rl.make_env(
            "steady",
            1,
            seed=123,
            spare_plumes=0,
            **fixed(source=tuple(src[i].tolist()), downstream=d[0], crosswind=d[1], lost_after=500.0),
        )
        r1 = alone.rollout(30, UpflowPolicy(), break_when_any_done=False)
        steps = r1.shape[-1]
        torch.testing.assert_close(r1["next", "position"][0], ro["next", "position"][i, :steps])
        torch.testing.assert_close(r1["next", "concentration"][0], ro["next", "concentration"][i, :steps])
        torch.testing.assert_close(r1["next", "reward"][0], ro["next", "reward"][i, :steps])


def test_partial_reset_touches_only_the_masked_rows():
    env = standard_transforms(plume_rl.make_env("paper", 4, seed=0, lost_after=500.0, plume={"spin_up": 30.0}))
    td = env.reset()
    for _ in range(5):
        td = env.step(td.update(act(env, 0.3)))["next"]
    before = td.clone()
    mask = torch.tensor([True, False, True, False]).unsqueeze(-1)
    # TorchRL merges the reset rows into the tensordict it is given, so pass the current one
    out = env.reset(before.clone().set("_reset", mask))
    keep = ~mask.squeeze(-1)
    for key in ["position", "time", "time_since_detection", "course", "episode_reward"]:
        assert torch.equal(out[key][keep], before[key][keep]), key
    assert (out["time"][mask.squeeze(-1)] == 0).all()
    assert (out["time_since_detection"][mask.squeeze(-1)] == 0).all()
    assert (out["episode_reward"][mask.squeeze(-1)] == 0).all()
    assert not torch.equal(out["position"][0], before["position"][0])


def test_partial_resets_during_rollout_redraw_plumes():
    env = plume_rl.make_env("paper", 4, seed=0, max_steps=15, plume={"spin_up": 20.0})
    ro = env.rollout(50, UpflowPolicy(), break_when_any_done=False)
    # every row finished several episodes; each new episode restarts the clock and may move the source
    t = ro["time"].squeeze(-1)
    assert (t == 0).sum() >= 4 * 3
    src = ro["truth", "source"]
    assert (src[:, 1:] != src[:, :-1]).any(-1).sum() >= 4


def test_shared_plume_vehicles_see_the_same_plume():
    env = plume_rl.make_env("steady", 4, seed=0, vehicles_per_plume=2, **STILL)
    td = env.reset()
    src = td["truth", "source"]
    assert torch.equal(src[0], src[1]) and torch.equal(src[2], src[3])
    assert not torch.equal(src[0], src[2])
    # a partial reset of one vehicle keeps its plume
    out = env.reset(td.clone().set("_reset", torch.tensor([[True], [False], [False], [False]])))
    assert torch.equal(out["truth", "source"][0], src[0])


def test_spare_plumes_pool_serves_resets():
    env = plume_rl.make_env("paper", 2, seed=0, max_steps=10, spare_plumes=2, plume={"spin_up": 5.0})
    env.rollout(40, UpflowPolicy(), break_when_any_done=False)
    assert env.spare_plumes >= 2
    assert env.plume_state.batch_size[0] == 2


def test_public_field_queries():
    env = plume_rl.make_env("steady", 2, seed=0, **fixed(downstream=20.0))
    env.reset()
    xs = torch.linspace(0, 100, 11)
    pts = torch.stack(torch.meshgrid(xs, xs, indexing="xy"), -1).reshape(1, -1, 2).expand(2, -1, -1)
    c = env.concentration_at(pts)
    u = env.flow_at(pts)
    assert c.shape == (2, 121) and u.shape == (2, 121, 2)
    assert torch.allclose(u, torch.tensor([1.0, 0.0]).expand_as(u))
    assert c.max() > 0 and (c >= 0).all()


def test_set_seed_then_reset_repeats_the_episode():
    env = plume_rl.make_env("paper", 2, seed=0, plume={"spin_up": 20.0})
    env.set_seed(11)
    a = env.rollout(20, UpflowPolicy(), break_when_any_done=False)
    env.set_seed(11)
    b = env.rollout(20, UpflowPolicy(), break_when_any_done=False)
    assert torch.equal(a["next", "position"], b["next", "position"])
    torch.testing.assert_close(a["next", "concentration"], b["next", "concentration"])


def test_vehicle_state_lives_in_the_tensordict():
    # The env reads the vehicle's state from its input (as TorchRL's pendulum): move the vehicle in the tensordict,
    # wind its timers on, and the step continues from there.
    env = plume_rl.make_env("steady", 2, seed=0, max_steps=50, lost_after=500.0, **fixed(downstream=30.0))
    assert {"position", "time", ("vehicle", "since"), ("vehicle", "steps")} <= set(env.state_spec.keys(True, True))
    td = env.reset()
    assert (td["vehicle", "steps"] == 0).all() and (td["vehicle", "since"] == 0).all()
    td["position"] = torch.tensor([[10.0, 20.0], [30.0, 40.0]])
    td["time"] = torch.tensor([[7.0], [0.0]])
    td["vehicle", "steps"] = torch.tensor([[49], [3]])
    out = env.step(td.update(act(env, 0.0)))["next"]
    step = env.scenario.vehicle_speed * env.scenario.dt
    torch.testing.assert_close(out["position"], torch.tensor([[10.0 + step, 20.0], [30.0 + step, 40.0]]))
    assert out["time"].flatten().tolist() == [7.0 + env.scenario.dt, env.scenario.dt]
    assert out["vehicle", "steps"].flatten().tolist() == [50, 4]
    assert out["truncated"].flatten().tolist() == [True, False]  # row 0 reached max_steps
    for name in ("_pos", "_heading", "_time", "_since", "_steps"):
        assert not hasattr(env, name), name


def test_a_plume_serves_episodes_per_plume_episodes_then_is_redrawn():
    env = plume_rl.make_env("steady", 3, seed=0, episodes_per_plume=2, max_steps=4, plume={"spin_up": 5.0})
    td = env.reset()
    sources = [td["truth", "source"].clone()]
    for _ in range(3):  # three episodes, every row truncated at step 4 (partial resets of all rows together)
        for _ in range(4):
            td["action"] = torch.zeros(3, 1)
            _, td = env.step_and_maybe_reset(td)
        sources.append(td["truth", "source"].clone())
    assert torch.equal(sources[1], sources[0])  # the second episode runs on the same plume
    assert not torch.equal(sources[2], sources[1])  # the third on a new one
    assert torch.equal(sources[3], sources[2])
    assert (td["time"] == 0).all() and (td["vehicle", "steps"] == 0).all()  # a new episode nonetheless
    full = env.reset()  # a full reset always redraws
    assert not torch.equal(full["truth", "source"], sources[3])
    with pytest.raises(ValueError, match="episodes_per_plume"):
        plume_rl.make_env("steady", 1, episodes_per_plume=0)


def test_ever_detected_is_the_running_max_of_detection_within_each_episode():
    """``ever_detected`` against its definition, over episodes that end (and restart) at different steps."""
    env = standard_transforms(
        plume_rl.make_env("paper", 8, seed=3, max_steps=25, plume={"spin_up": 30.0}),
        history=2,
        extra_features=["ever_detected"],
    )
    check_env_specs(env, seed=0)
    ro = env.rollout(80, RandomHeadingPolicy(seed=1), break_when_any_done=False)
    assert ro["observation"].shape[-1] == 10 and ro["history"].shape[-1] == 2 * 11
    det, ever = ro["detection"].squeeze(-1) > 0.5, ro["ever_detected"].squeeze(-1)
    ref = torch.zeros_like(ever)
    for t in range(ro.shape[1]):
        fresh = ro["is_init"][:, t].squeeze(-1) if t else torch.ones_like(det[:, 0])
        prev = torch.zeros_like(det[:, 0]) if t == 0 else ref[:, t - 1] > 0.5
        ref[:, t] = (det[:, t] | (prev & ~fresh)).float()
    assert torch.equal(ever, ref)
    # it is the observation's last entry, unscaled, and it goes both ways: rows that find the plume, then restart
    assert torch.equal(ro["observation"][..., -1], ever)
    assert (ever[:, 1:] < ever[:, :-1]).any() and (ever[:, 1:] > ever[:, :-1]).any()


def test_detection_offset_is_the_position_from_the_last_detection_point():
    """``detection_offset`` against its definition: from the reset point, then from each detection's point."""
    env = standard_transforms(
        plume_rl.make_env("paper", 8, seed=3, max_steps=25, plume={"spin_up": 30.0}),
        extra_features=["detection_offset", "ever_detected"],
    )
    check_env_specs(env, seed=0)
    ro = env.rollout(80, RandomHeadingPolicy(seed=1), break_when_any_done=False)
    pos, det, off = ro["position"], ro["detection"].squeeze(-1) > 0.5, ro["detection_offset"]
    anchor = pos[:, 0].clone()
    for t in range(ro.shape[1]):
        fresh = ro["is_init"][:, t].squeeze(-1) if t else torch.ones_like(det[:, 0])
        anchor = torch.where((fresh | det[:, t]).unsqueeze(-1), pos[:, t], anchor)
        torch.testing.assert_close(off[:, t], pos[:, t] - anchor)
    assert (off.norm(dim=-1) > 5.0).any()  # some rows searched far from their anchor
    assert (det & ~ro["is_init"].squeeze(-1)).any()  # and some moved their anchor on a detection
    # in the observation: scaled by the distance covered in lost_after (1 m/s x 60 s), before ever_detected
    torch.testing.assert_close(ro["observation"][..., 9:11], off / 60.0)
    assert torch.equal(ro["observation"][..., 11], ro["ever_detected"].squeeze(-1))
    # every feature there is has its scale
    from plume_rl.transforms import EXTRA_FEATURES, feature_scales

    assert feature_scales(1.0, 60.0, extra_features=list(EXTRA_FEATURES)).shape == (9 + sum(EXTRA_FEATURES.values()),)


def test_extra_features_reject_unknown_and_repeated_names():
    env = plume_rl.make_env("paper", 2, seed=0, plume={"spin_up": 10.0})
    with pytest.raises(ValueError, match="unknown feature 'ever_detcted'"):
        standard_transforms(env, extra_features=["ever_detcted"])
    with pytest.raises(ValueError, match="'ever_detected' is given twice"):
        standard_transforms(env, extra_features=["ever_detected", "ever_detected"])


def test_source_offset_is_the_source_seen_from_the_vehicle_at_every_step_and_reset():
    from plume_rl.transforms import SourceOffset

    env = standard_transforms(plume_rl.make_env("paper", 4, seed=2, max_steps=15, plume={"spin_up": 20.0}))
    env.append_transform(SourceOffset(scale=50.0))
    check_env_specs(env, seed=0)
    ro = env.rollout(40, RandomHeadingPolicy(seed=0), break_when_any_done=False)
    for td in (ro, ro["next"]):
        torch.testing.assert_close(td["source_offset"], (td["truth", "source"] - td["position"]) / 50.0)
    # the episodes restarted (new sources) within the rollout, and the offset followed them
    assert (ro["is_init"][:, 1:]).any() and ro["truth", "source"].unique(dim=1).shape[1] > 1
    with pytest.raises(ValueError, match="scale must be > 0"):
        SourceOffset(scale=0.0)
