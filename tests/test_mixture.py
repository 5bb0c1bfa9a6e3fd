"""The scenario mixture (domain randomisation over a list of scenarios): specs, rows, scales, seeding, bad input."""

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from plume_rl import make_env
from plume_rl.envs.mixture import ScenarioMixtureEnv
from plume_rl.envs.scenario import load_scenario

pytestmark = pytest.mark.usefixtures("one_thread")

QUICK = {"max_steps": 20, "plume": {"spin_up": 20.0}}


def test_a_mixture_passes_the_spec_checks_and_each_block_runs_its_own_scenario():
    env = make_env(["steady", "meander"], 6, seed=0, transforms=True, **QUICK)
    check_env_specs(env)
    assert isinstance(env.base_env, ScenarioMixtureEnv) and env.batch_size == (6,)
    td = env.rollout(25, break_when_any_done=False)
    flow = td["next", "flow"]
    # steady is a uniform 1 m/s flow along +x; meander's Farrell flow is not
    torch.testing.assert_close(flow[:3], torch.tensor([1.0, 0.0]).expand_as(flow[:3]))
    assert not torch.allclose(flow[3:], torch.tensor([1.0, 0.0]).expand_as(flow[3:]))
    assert td["next", "done"].any(), "no episode ended: the test saw no partial reset"
    # the observation stack scales each row by its own scenario (meander's mean flow is 0.7 m/s)
    norm = [t for t in env.transform if type(t).__name__ == "ObservationNorm"][0]
    assert norm.scale.shape == (6, 9)
    torch.testing.assert_close(norm.scale[:3, 0], torch.ones(3))
    torch.testing.assert_close(norm.scale[3:, 0], torch.full((3,), 1 / 0.7))


def test_a_seeded_mixture_repeats_itself():
    def roll():
        env = make_env(["paper", "turbulent"], 4, seed=3, **QUICK)
        torch.manual_seed(0)
        return env.rollout(15, break_when_any_done=False)["next", "position"]

    torch.testing.assert_close(roll(), roll())


def test_scenarios_that_cannot_share_an_env_are_refused_naming_the_key():
    with pytest.raises(ValueError, match="differ in 'dt'"):
        ScenarioMixtureEnv([load_scenario("paper"), load_scenario("paper", dt=0.5)], 4)
    with pytest.raises(ValueError, match="two or more"):
        ScenarioMixtureEnv([load_scenario("paper")], 4)
    with pytest.raises(ValueError, match="multiple of the 2 scenarios"):
        make_env(["paper", "steady"], 5)
    with pytest.raises(ValueError, match="vehicles_per_plume=2"):
        make_env(["paper", "steady"], 6, vehicles_per_plume=2)


def test_the_training_env_of_a_recipe_with_env_scenarios_is_a_mixture():
    from plume_rl.training.collection import WorkerEnv
    from plume_rl.training.recipe import load_recipe

    cfg = load_recipe("lstm_ddpg_supervised_ladder")
    assert cfg.env.training_scenario(cfg.scenario) == ("steady", "paper", "meander", "turbulent")
    env = WorkerEnv(cfg.env.training_scenario(cfg.scenario), 8, seed=1, overrides=QUICK).build()
    assert [sc.name for sc in env.base_env.scenarios] == ["steady", "paper", "meander", "turbulent"]
    check_env_specs(env)
    with pytest.raises(ValueError, match="env.scenarios"):
        load_recipe("lstm_ddpg_supervised_ladder", ["env.num_envs=36"])
    with pytest.raises(ValueError, match="unknown scenario 'nowhere'"):
        load_recipe("lstm_ddpg_supervised_ladder", ["env.scenarios=[paper,nowhere]"])
    with pytest.raises(ValueError, match="give two or more"):
        load_recipe("lstm_ddpg_supervised_ladder", ["env.scenarios=[paper]"])
