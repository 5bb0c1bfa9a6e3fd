"""plume-rl: TorchRL-native plume tracing for autonomous underwater vehicles."""

from plume_rl.envs import OUTCOMES, PlumeTracingEnv, Scenario, available_scenarios, load_scenario, make_env

__all__ = ["OUTCOMES", "PlumeTracingEnv", "Scenario", "available_scenarios", "load_scenario", "make_env"]
__version__ = "0.1.0"
