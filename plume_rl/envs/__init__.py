"""TorchRL and Gymnasium environments for plume tracing."""

from plume_rl.envs.factory import make_env
from plume_rl.envs.plume_tracing import OUTCOMES, PlumeTracingEnv
from plume_rl.envs.scenario import Scenario, available_scenarios, load_scenario

__all__ = ["OUTCOMES", "PlumeTracingEnv", "Scenario", "available_scenarios", "load_scenario", "make_env"]
