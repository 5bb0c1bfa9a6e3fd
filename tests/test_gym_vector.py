"""The Gymnasium vector env over the batched simulator, the feature observation, torchrl's GymEnv and SB3's VecEnv."""

import gymnasium
import numpy as np
import pytest
import torch

import plume_rl  # noqa: F401 - registers the env
from plume_rl.envs.gym import ENV_ID, PlumeTracingGymEnv
from plume_rl.envs.gym_vector import PlumeTracingVectorEnv
from plume_rl.physics import fused as fused_loops

pytestmark = pytest.mark.usefixtures("one_thread")

needs_numba = pytest.mark.skipif(not fused_loops.AVAILABLE, reason="needs Numba (the fast extra)")
FAST = {"scenario": "steady", "max_steps": 6, "plume": {"spin_up": 10.0}}


def _check_batch(env, obs, n):
    """What a Gymnasium vector env promises of its data: shapes, dtypes, and values inside the spaces."""
    assert env.observation_space.contains(obs), "observation outside observation_space"
    items = obs.values() if isinstance(obs, dict) else [obs]
    assert all(v.shape[0] == n and v.dtype == np.float32 for v in items)


@pytest.mark.parametrize("observation", ["raw", "features"])
def test_make_vec_builds_the_batched_vector_env(observation):
    mode = "vector_entry_point"
    envs = gymnasium.make_vec(ENV_ID, num_envs=5, vectorization_mode=mode, observation=observation, **FAST)
    assert isinstance(envs, gymnasium.vector.VectorEnv) and isinstance(envs.unwrapped, PlumeTracingVectorEnv)
    assert envs.num_envs == 5 and envs.action_space.shape == (5, 1)
    obs, info = envs.reset(seed=0)
    _check_batch(envs, obs, 5)
    assert info["outcome"].tolist() == ["running"] * 5 and info["source"].shape == (5, 2)
    for _ in range(8):
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
        _check_batch(envs, obs, 5)
        assert reward.shape == terminated.shape == truncated.shape == (5,) and reward.dtype == np.float64
        assert terminated.dtype == truncated.dtype == np.bool_
    envs.close()


def _rollout(envs, actions):
    out = [envs.reset(seed=3)]
    out += [envs.step(a) for a in actions]
    return out


def test_next_step_autoreset_ignores_the_action_and_starts_the_next_episode():
    envs = PlumeTracingVectorEnv(4, **FAST)
    actions = [np.full((4, 1), 0.3 * i, dtype=np.float32) for i in range(15)]
    steps = _rollout(envs, actions)
    t = [s[0]["time"][:, 0] for s in steps]
    ended = np.zeros(4, dtype=bool)  # rows whose episode ended in the previous step
    for i in range(1, len(steps)):
        _, reward, terminated, truncated, _ = steps[i]
        # rows that ended last step: their first observation, reward 0, no termination or truncation
        assert (t[i][ended] == 0).all() and (reward[ended] == 0).all()
        assert not (terminated[ended] | truncated[ended]).any()
        assert (t[i][~ended] > 0).all()  # every other row stepped
        ended = terminated | truncated
    assert any((s[2] | s[3]).any() for s in steps[1:]), "no episode ended: the test saw no autoreset"
    # the same seed and actions give the same data
    again = _rollout(PlumeTracingVectorEnv(4, **FAST), actions)
    assert all(np.array_equal(a[0]["position"], b[0]["position"]) for a, b in zip(steps, again, strict=True))


@pytest.mark.parametrize("fused", [False, pytest.param(True, marks=needs_numba)])
def test_a_one_env_vector_matches_the_single_env(fused):
    single = PlumeTracingGymEnv(**{**FAST, "plume": {**FAST["plume"], "fused": fused}})
    vec = PlumeTracingVectorEnv(1, fused=fused, **FAST)
    o1, _ = single.reset(seed=5)
    o2, _ = vec.reset(seed=5)
    for i in range(5):
        a = np.array([0.4 * i], dtype=np.float32)
        assert all(np.array_equal(o1[k], o2[k][0]) for k in o1)
        o1, r1, *_ = single.step(a)
        o2, r2, *_ = vec.step(a.reshape(1, 1))
        assert r1 == r2[0]


def test_the_vector_env_picks_the_fused_loops_where_numba_is_and_says_so():
    default = PlumeTracingVectorEnv(2, **FAST)
    assert default.scenario.plume.fused is fused_loops.AVAILABLE
    assert default.metadata["plume_core"] == ("fused" if fused_loops.AVAILABLE else "eager")
    assert default.scenario.plume.spin_up == 10.0  # the rest of the plume override is kept
    eager = PlumeTracingVectorEnv(2, fused=False, **FAST)
    assert not eager.scenario.plume.fused and eager.metadata["plume_core"] == "eager"
    given = PlumeTracingVectorEnv(2, scenario="steady", max_steps=6, plume={"spin_up": 10.0, "fused": False})
    assert not given.scenario.plume.fused  # an explicit override is obeyed
    with pytest.raises(ValueError, match="fused=True contradicts the override"):
        PlumeTracingVectorEnv(2, fused=True, scenario="steady", plume={"fused": False})


def test_same_step_autoreset_reports_the_final_observation():
    envs = PlumeTracingVectorEnv(3, autoreset_mode="same_step", **FAST)
    obs, _ = envs.reset(seed=1)
    for _ in range(FAST["max_steps"]):
        last = obs
        obs, reward, terminated, truncated, info = envs.step(np.zeros((3, 1), np.float32))
    done = terminated | truncated
    assert done.all()  # max_steps reached at the latest
    assert info["_final_obs"].all() and (obs["time"] == 0).all()  # already the next episode's start
    final = info["final_obs"]
    assert all(final[i]["time"][0] > last["time"][i, 0] for i in range(3))
    assert {info["final_info"][i]["outcome"] for i in range(3)} <= {"found", "lost", "out", "timeout"}


def test_reset_mask_resets_only_those_rows():
    envs = PlumeTracingVectorEnv(4, **FAST)
    envs.reset(seed=0)
    envs.step(np.zeros((4, 1), np.float32))
    obs, _ = envs.reset(options={"reset_mask": np.array([True, False, True, False])})
    assert obs["time"][:, 0].tolist() == [0.0, 1.0, 0.0, 1.0]
    with pytest.raises(ValueError, match="reset_mask must be a bool array of shape"):
        envs.reset(options={"reset_mask": np.array([1, 0, 1, 0])})


def test_bad_arguments_fail_loudly():
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        PlumeTracingVectorEnv(2, frameskip=4)
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        PlumeTracingGymEnv(frameskip=4)
    with pytest.raises(ValueError, match="observation must be one of"):
        PlumeTracingVectorEnv(2, observation="pixels")
    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        PlumeTracingVectorEnv(2, autoreset_mode="disabled")
    envs = PlumeTracingVectorEnv(2, **FAST)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros((2, 1), np.float32))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match="one heading per sub-env"):
        envs.step(np.zeros((3, 1), np.float32))
    with pytest.raises(ValueError, match="non-finite heading in row"):
        envs.step(np.array([[0.0], [np.nan]], np.float32))
    envs.step(np.zeros((2, 1), np.float32))  # still usable
    with pytest.raises(ValueError, match="one integer seed"):
        envs.reset(seed=[1, 2])


def test_feature_observation_of_the_single_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    env = PlumeTracingGymEnv(observation="features", **FAST)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (9,) and env.observation_space.contains(obs)


def test_torchrl_gymenv_builds_the_registered_env():
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv(ENV_ID, **FAST)
    check_env_specs(env)
    td = env.rollout(4)
    assert td["next", "position"].shape == (4, 2)


def test_sb3_trains_on_the_vec_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from plume_rl.envs.sb3 import PlumeVecEnv

    env = PlumeVecEnv(4, seed=0, **FAST)
    env.seed(7)
    obs = env.reset()
    assert obs.shape == (4, 9)
    ended = []
    for _ in range(FAST["max_steps"]):
        obs, reward, dones, infos = env.step(np.zeros((4, 1), np.float32))
        ended += [i for i, d in zip(infos, dones, strict=True) if d]
    assert ended and all(i["terminal_observation"].shape == (9,) and "TimeLimit.truncated" in i for i in ended)
    torch.manual_seed(0)
    model = PPO("MlpPolicy", VecMonitor(env), n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (4, 1)


def test_an_sb3_model_file_is_a_policy_and_a_bad_one_is_refused(tmp_path):
    pytest.importorskip("stable_baselines3")
    import zipfile

    from stable_baselines3 import PPO

    from plume_rl.envs.sb3 import PlumeVecEnv
    from plume_rl.evaluation import evaluate
    from plume_rl.policies import resolve_policy

    model = PPO("MlpPolicy", PlumeVecEnv(2, seed=0, **FAST), n_steps=8, batch_size=16, seed=0, device="cpu")
    model.save(tmp_path / "m.zip")
    spec = resolve_policy(tmp_path / "m.zip")
    assert spec.name == "m" and spec.metadata["observation"] == "features"
    report = evaluate(spec, "steady", episodes=4, num_envs=4, overrides={"max_steps": 6, "plume": {"spin_up": 10.0}})
    assert len(report.records) == 4
    # the policy module acts as SB3's own deterministic predict does
    env = plume_rl.make_env("steady", num_envs=3, seed=1, transforms=True)
    td = spec.build(env)(env.reset())
    expected, _ = model.predict(td["observation"].numpy(), deterministic=True)
    np.testing.assert_allclose(td["action"].numpy(), expected, rtol=0, atol=0)
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as z:
        z.writestr("readme.txt", "not a model")
    with pytest.raises(ValueError, match="not a Stable-Baselines3 model file"):
        resolve_policy(tmp_path / "other.zip")
