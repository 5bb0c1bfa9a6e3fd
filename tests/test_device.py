"""The GPU code path, run on the CPU: every tensor plume-rl makes follows the env's (or the recipe's) device.

No GPU is needed. :class:`~_device_check.ForeignDefaultDevice` makes any tensor that plume-rl creates without naming
a device a ``meta`` tensor, so code that would leave a tensor on the CPU beside a ``cuda`` env fails here the way it
would fail on a GPU: the env, the transform stack, every built-in policy through both episode runners, and every
recipe, with ``device="cpu"`` passed through the same code a ``device="cuda"`` run takes.
"""

import pytest
import torch
from _device_check import ForeignDefaultDevice
from torchrl.envs.utils import check_env_specs

import plume_rl
from plume_rl.evaluation import evaluate, run_episodes
from plume_rl.physics import fused
from plume_rl.policies import resolve_policy
from plume_rl.training.runner import train

pytestmark = pytest.mark.usefixtures("one_thread")


LEAKY = """
def leaky(env):
    td = env.reset()
    td["action"] = torch.zeros(env.batch_size[0], 1)  # a fresh tensor without device=, beside the env's
    return td["action"] + td["heading"]
"""


def test_the_check_catches_a_device_less_tensor():
    namespace = {"__name__": "plume_rl.leaky", "torch": torch}  # code that the check takes for plume-rl's
    exec(LEAKY, namespace)
    env = plume_rl.make_env("steady", num_envs=2, seed=0, device="cpu")
    with ForeignDefaultDevice() as mode, pytest.raises((RuntimeError, NotImplementedError), match="meta"):
        namespace["leaky"](env)
    assert len(mode.caught) == 1 and "torch.zeros" in mode.caught[0]
    namespace["__name__"] = "someone_else"  # the same code outside plume-rl is left alone
    with ForeignDefaultDevice() as mode:
        namespace["leaky"](env)
    assert mode.caught == []


@pytest.mark.parametrize("transforms", [False, True], ids=["env", "env+transforms"])
@pytest.mark.parametrize("vehicles_per_plume", [1, 4])
def test_env_and_transforms_follow_the_device(transforms, vehicles_per_plume):
    with ForeignDefaultDevice() as mode:
        env = plume_rl.make_env(
            "paper",
            num_envs=8,
            seed=0,
            device="cpu",
            transforms=transforms,
            vehicles_per_plume=vehicles_per_plume,
            max_steps=20,
            plume={"spin_up": 10.0, "fused": fused.AVAILABLE},
        )
        check_env_specs(env)
        td = env.reset()
        for _ in range(45):  # past max_steps: partial resets, spare plumes swapped in
            td["action"] = torch.rand(8, 1, device="cpu") * 6 - 3
            _, td = env.step_and_maybe_reset(td)
    assert mode.caught == []
    assert td["position"].device == torch.device("cpu")


@pytest.mark.parametrize("policy", ["upflow", "random", "surge-cast", "infotaxis", "dp"])
def test_policies_follow_the_device(policy):
    with ForeignDefaultDevice() as mode:
        report = evaluate(resolve_policy(policy), "steady", episodes=4, num_envs=4, device="cpu")
        env = plume_rl.make_env("steady", num_envs=4, seed=0, device="cpu", transforms=True)
        records = run_episodes(env, resolve_policy(policy).build(env), 4)
    assert mode.caught == []
    assert len(report.records) == 4 and len(records) == 4


DDPG_TINY = [
    "scenario=steady",
    "device=cpu",
    "env.num_envs=4",
    "env.overrides.max_steps=30",
    "env.overrides.plume.spin_up=20",
    "collector.frames_per_batch=64",
    "collector.total_frames=128",
    "optim.updates_per_batch=2",
    "optim.batch_size=8",
    "replay.capacity=4000",
    "eval.episodes=4",
    "eval.num_envs=4",
]
SUPERVISED = [
    "replay.slice_len=8",
    "pretrain.episodes=4",
    "pretrain.bc_steps=5",
    "pretrain.critic_steps=5",
    "pretrain.expert_frames=128",
    "pretrain.only_successful=false",
    "pretrain.num_envs=4",
    "pretrain.dagger_rounds=1",
    "pretrain.dagger_frames=64",
    "pretrain.dagger_bc_steps=5",
    "eval.interim_episodes=4",
]
PPO_TINY = [
    "scenario=steady",
    "device=cpu",
    "env.num_envs=4",
    "env.overrides.max_steps=30",
    "collector.frames_per_batch=128",
    "collector.total_frames=128",
    "optim.ppo_epochs=1",
    "eval.episodes=4",
    "eval.num_envs=4",
]


@pytest.mark.parametrize(
    ("recipe", "overrides"),
    [
        ("ddpg", [*DDPG_TINY, "env.history=2"]),
        ("lstm_ddpg_supervised", DDPG_TINY + SUPERVISED),  # demonstrations, cloning, DAgger, critic warm-up, RL
        ("ppo", PPO_TINY),
        ("lstm_ppo", PPO_TINY),
    ],
)
def test_recipes_follow_the_device(recipe, overrides, tmp_path):
    with ForeignDefaultDevice() as mode:
        _, summary = train(recipe, overrides, root=tmp_path)
    assert mode.caught == []
    assert 0.0 <= summary["success_rate"] <= 1.0
