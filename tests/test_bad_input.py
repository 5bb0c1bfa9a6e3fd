"""Bad input at the edges: non-finite actions, non-finite or oversized configurations, and seeding hygiene."""

import math
import re

import pytest
import torch

import plume_rl
from plume_rl.config import ConfigError
from plume_rl.envs.scenario import check_plume_memory, load_scenario
from plume_rl.training.recipe import load_recipe

pytestmark = pytest.mark.usefixtures("one_thread")


def _run(env, actions):
    td = env.reset()
    for a in actions:
        td["action"] = a.clone()
        _, td = env.step_and_maybe_reset(td)
    return td


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(("k", "transforms"), [(1, False), (4, False), (1, True)])
def test_a_non_finite_action_is_refused_and_leaves_the_env_usable(bad, k, transforms):
    make = lambda: plume_rl.make_env(  # noqa: E731
        "paper", num_envs=8, seed=3, vehicles_per_plume=k, transforms=transforms, max_steps=12
    )
    actions = [torch.rand(8, 1, generator=torch.Generator().manual_seed(i)) * 6 - 3 for i in range(20)]
    env, twin = make(), make()
    td = env.reset()
    for i, a in enumerate(actions):
        if i == 5:  # one bad step, refused: it changes nothing
            poisoned = a.clone()
            poisoned[2] = bad
            poisoned[6] = bad
            td["action"] = poisoned
            with pytest.raises(ValueError, match=r"action: non-finite heading in row\(s\) 2, 6 of 8"):
                env.step(td.clone())
        td["action"] = a.clone()
        _, td = env.step_and_maybe_reset(td)
    ref = _run(twin, actions)  # the same actions, without the bad step
    assert torch.isfinite(td["position"]).all()
    torch.testing.assert_close(td["position"], ref["position"], rtol=0, atol=0)
    torch.testing.assert_close(td["concentration"], ref["concentration"], rtol=0, atol=0)


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"vehicle_speed": math.inf}, "vehicle_speed"),
        ({"dt": math.nan}, "dt"),
        ({"plume": {"release_rate": -math.inf}}, "plume.release_rate"),
        ({"flow": {"speed": math.inf}}, "flow.speed"),
        ({"region": [0.0, 100.0, 0.0, math.inf]}, "region[3]"),
    ],
)
def test_non_finite_scenario_values_name_their_key(overrides, key):
    with pytest.raises(ConfigError, match=rf"'{re.escape(key)}'.*expected a finite number"):
        load_scenario("paper", **overrides)


def test_non_finite_recipe_values_name_their_key():
    with pytest.raises(ConfigError, match=r"'optim.lr_actor'.*expected a finite number, got inf"):
        load_recipe("ddpg", ["optim.lr_actor=.inf"])
    with pytest.raises(ConfigError, match=r"vehicle_speed'.*expected a finite number, got nan"):
        load_recipe("ddpg", ["env.overrides.vehicle_speed=.nan"])


def test_a_plume_too_big_for_the_machine_is_refused_before_allocation():
    with pytest.raises(ConfigError, match=r"plume.release_rate 1e\+12 /s x plume.max_age .* GiB of plume state"):
        plume_rl.make_env("paper", num_envs=4, plume={"release_rate": 1e12})
    sc = load_scenario("paper")
    slots = math.ceil(sc.plume.release_rate * sc.plume.max_age)
    check_plume_memory(sc, 10, limit_bytes=slots * 10 * 13)  # exactly fits: fine
    with pytest.raises(ConfigError, match="num_envs, vehicles_per_plume"):
        check_plume_memory(sc, 11, limit_bytes=slots * 10 * 13)


def test_building_and_running_an_env_leaves_the_global_generator_alone():
    torch.manual_seed(0)
    expected = torch.rand(5)
    for seed in (None, 7):
        torch.manual_seed(0)
        env = plume_rl.make_env("paper", num_envs=4, seed=seed, transforms=True)
        td = env.reset()
        for _ in range(3):
            td["action"] = torch.zeros(4, 1)
            _, td = env.step_and_maybe_reset(td)
        assert torch.equal(torch.rand(5), expected), f"seed={seed}"
    # seed=None still gives independent envs (seeded from the OS)
    a, b = (plume_rl.make_env("paper", num_envs=4).reset()["position"] for _ in range(2))
    assert not torch.equal(a, b)
