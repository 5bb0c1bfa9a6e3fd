"""The Gymnasium view of the plume-tracing env (plume_rl.envs.gym)."""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from plume_rl.envs.gym import ENV_ID, OBS_KEYS, PlumeTracingGymEnv, register_gym_envs
from plume_rl.envs.plume_tracing import OUTCOMES

# Warnings check_env gives that the design cannot avoid: the action space is the heading in [-pi, pi] (not
# [-1, 1]), and flow (unbounded, with Gaussian noise) and concentration (no upper bound) have infinite bounds.
UNAVOIDABLE = (
    "For Box action spaces, we recommend using a symmetric and normalized space",
    "A Box observation space maximum value is infinity",
    "A Box observation space minimum value is -infinity",
)

FAST = {"scenario": "steady", "plume": {"spin_up": 20.0, "max_age": 60.0}}


@pytest.fixture(scope="module", autouse=True)
def _registered():
    register_gym_envs()


def _make(**kw):
    return gymnasium.make(ENV_ID, **{**FAST, **kw})


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info)]
    for a in actions:
        step = env.step(np.array([a], dtype=np.float32))
        out.append(step)
        if step[2] or step[3]:
            break
    return out


def _same(a, b):
    for (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) in zip(a, b, strict=True):
        assert all(np.array_equal(o1[k], o2[k]) for k in OBS_KEYS)
        assert (r1, te1, tr1, i1["outcome"]) == (r2, te2, tr2, i2["outcome"])
        assert np.array_equal(i1["source"], i2["source"])


def test_register_is_idempotent_and_import_registers():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_gym_envs()
        register_gym_envs()
    assert ENV_ID in gymnasium.registry
    spec = gymnasium.spec(ENV_ID)
    assert spec.max_episode_steps is None  # the env truncates itself: make() must add no TimeLimit


@pytest.mark.parametrize("scenario", ["steady", "paper"])
def test_check_env_passes(scenario):
    env = _make(scenario=scenario, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    unexpected = [str(w.message) for w in caught if not any(u in str(w.message) for u in UNAVOIDABLE)]
    assert unexpected == []
    env.close()


def test_spaces_types_and_shapes():
    env = _make(seed=1)
    assert isinstance(env.unwrapped, PlumeTracingGymEnv)
    assert env.action_space == gymnasium.spaces.Box(-np.pi, np.pi, (1,), np.float32)
    shapes = {"position": (2,), "heading": (1,), "flow": (2,), "concentration": (1,), "detection": (1,), "time": (1,)}
    assert {k: s.shape for k, s in env.observation_space.spaces.items()} == shapes
    assert all(s.dtype == np.float32 for s in env.observation_space.spaces.values())
    assert env.observation_space["heading"].high[0] == np.float32(math.pi)
    assert env.observation_space["concentration"].low[0] == 0.0
    assert (env.observation_space["detection"].low[0], env.observation_space["detection"].high[0]) == (0.0, 1.0)

    obs, info = env.reset(seed=3)
    assert obs.keys() == env.observation_space.spaces.keys()
    assert obs in env.observation_space
    assert all(isinstance(v, np.ndarray) and v.dtype == np.float32 and v.shape == shapes[k] for k, v in obs.items())
    assert obs["time"][0] == 0.0
    assert info["outcome"] == "running"
    assert info["source"].shape == (2,) and info["source"].dtype == np.float32

    obs2, reward, terminated, truncated, info2 = env.step(np.array([0.5], dtype=np.float32))
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert obs2 in env.observation_space
    assert obs2["time"][0] == pytest.approx(1.0)
    assert obs2["heading"][0] == pytest.approx(0.5)
    np.testing.assert_allclose(obs2["position"], obs["position"] + [math.cos(0.5), math.sin(0.5)], rtol=1e-5)
    assert obs2["detection"][0] == float(obs2["concentration"][0] >= 0.05)
    np.testing.assert_array_equal(info2["source"], info["source"])
    env.step(0.0)  # a plain float is a valid heading too
    with pytest.raises(ValueError, match="one heading"):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], dtype=np.float32))


def test_same_seed_same_trajectory():
    actions = np.random.default_rng(0).uniform(-np.pi, np.pi, size=25)
    env_a, env_b = _make(seed=11), _make(seed=99)
    a = _rollout(env_a, 5, actions)
    _same(a, _rollout(env_b, 5, actions))  # a different constructor seed does not matter once reset is seeded
    _same(a, _rollout(env_a, 5, actions))  # the same env, reseeded after an episode
    other = _rollout(env_a, 6, actions)
    assert not np.array_equal(other[0][0]["position"], a[0][0]["position"])
    # Unseeded resets continue the seeded stream deterministically.
    env_a.reset(seed=5)
    env_b.reset(seed=5)
    _same(_rollout(env_a, None, actions[:5]), _rollout(env_b, None, actions[:5]))


def test_time_limit_is_the_scenarios():
    env = _make(max_steps=7, seed=0)
    assert env.spec.max_episode_steps == 7
    assert env.unwrapped.max_episode_steps == 7
    wrappers = []
    e = env
    while isinstance(e, gymnasium.Wrapper):
        wrappers.append(type(e).__name__)
        e = e.env
    assert "TimeLimit" not in wrappers
    env.reset(seed=0)
    for n in range(1, 8):
        obs, reward, terminated, truncated, info = env.step(np.array([math.pi / 2], dtype=np.float32))
        assert not terminated  # seed 0: the vehicle stays in the region and in the plume for 7 s
        assert truncated == (n == 7)
    assert info["outcome"] == "timeout"
    assert obs["time"][0] == pytest.approx(7.0)
    assert obs in env.observation_space


def test_episode_ends_with_a_valid_outcome():
    env = _make(seed=0)
    # Steering at the (ground-truth) source finds it.
    obs, info = env.reset(seed=2)
    for _ in range(env.unwrapped.max_episode_steps):
        d = info["source"] - obs["position"]
        obs, reward, terminated, truncated, info = env.step(np.array([math.atan2(d[1], d[0])], dtype=np.float32))
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["outcome"] == "found" and reward == 100.0
    # Sailing downstream ends the episode badly: out of the region, or lost.
    obs, info = env.reset(seed=2)
    for _ in range(env.unwrapped.max_episode_steps):
        obs, reward, terminated, truncated, info = env.step(np.array([0.0], dtype=np.float32))
        if terminated or truncated:
            break
    assert terminated and info["outcome"] in ("out", "lost") and reward == -100.0
    assert info["outcome"] in OUTCOMES


def test_bad_arguments():
    with pytest.raises(ValueError, match="render_mode"):
        PlumeTracingGymEnv("steady", render_mode="human")
    env = PlumeTracingGymEnv(**FAST)
    with pytest.raises(ValueError, match="options"):
        env.reset(seed=0, options={"x": 1})


def test_vector_env():
    envs = gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", **FAST)
    obs, info = envs.reset(seed=[0, 1])
    assert obs["position"].shape == (2, 2) and obs["position"].dtype == np.float32
    obs, reward, terminated, truncated, info = envs.step(np.zeros((2, 1), dtype=np.float32))
    assert reward.shape == (2,) and terminated.dtype == bool
    envs.close()
