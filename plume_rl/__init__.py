"""plume-rl: TorchRL-native plume tracing for autonomous underwater vehicles."""

from plume_rl.envs import OUTCOMES, PlumeTracingEnv, Scenario, available_scenarios, load_scenario, make_env

__all__ = [
    "OUTCOMES",
    "PlumeTracingEnv",
    "Scenario",
    "available_scenarios",
    "load_scenario",
    "make_env",
    "register_gym_envs",
]
__version__ = "0.1.0"

from plume_rl.envs.gym import register_gym_envs  # noqa: E402  (registers "plume_rl/PlumeTracing-v0" with gymnasium)

register_gym_envs()
