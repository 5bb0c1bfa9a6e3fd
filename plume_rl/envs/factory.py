"""``make_env``: the one call that builds a plume-tracing environment."""

from __future__ import annotations

import os
from typing import Any, Literal, overload

from torchrl.envs import EnvBase, TransformedEnv

from plume_rl.envs.plume_tracing import PlumeTracingEnv
from plume_rl.envs.scenario import Scenario, load_scenario

__all__ = ["make_env"]


@overload
def make_env(
    scenario: str | os.PathLike | Scenario = "paper",
    num_envs: int = 1,
    *,
    seed: int | None = None,
    device: str = "cpu",
    transforms: Literal[False] = False,
    spare_plumes: int | None = None,
    **overrides: Any,
) -> PlumeTracingEnv: ...


@overload
def make_env(
    scenario: str | os.PathLike | Scenario = "paper",
    num_envs: int = 1,
    *,
    seed: int | None = None,
    device: str = "cpu",
    transforms: Literal[True],
    spare_plumes: int | None = None,
    **overrides: Any,
) -> TransformedEnv: ...


def make_env(
    scenario: str | os.PathLike | Scenario | list | tuple = "paper",
    num_envs: int = 1,
    *,
    seed: int | None = None,
    device: str = "cpu",
    transforms: bool = False,
    spare_plumes: int | None = None,
    **overrides: Any,
) -> PlumeTracingEnv | TransformedEnv | EnvBase:
    """Builds a batched :class:`PlumeTracingEnv`, bare or under the standard observation stack.

    Args:
        scenario: A built-in scenario name (``paper``, ``steady``, ``meander``, ``turbulent``), a YAML path, or a
            :class:`Scenario`; or a list of them: a :class:`~plume_rl.envs.mixture.ScenarioMixtureEnv` with
            ``num_envs / len(list)`` vehicles on each (domain randomisation; the overrides apply to each).
        num_envs: Number of vehicles ``B``; must be a multiple of the scenario's ``vehicles_per_plume`` ``K``, and
            ``B / K`` independent plumes are simulated.
        seed: Seed of the env's random generator.
        device: Torch device.
        transforms: If true, return the env wrapped in the standard observation stack
            (:func:`plume_rl.transforms.standard_transforms`).
        spare_plumes: Plumes simulated ahead for partial resets (see :class:`PlumeTracingEnv`).
        **overrides: Scenario values to replace, e.g. ``max_steps=200`` or ``flow={"speed": 0.5}``.

    Returns:
        The environment (a ``TransformedEnv`` when ``transforms`` is true).

    Raises:
        ValueError: If ``num_envs`` is not a positive multiple of ``vehicles_per_plume``, or the scenario is invalid.
    """
    env: EnvBase
    if isinstance(scenario, list | tuple):  # domain randomisation: one block of vehicles per scenario
        from plume_rl.envs.mixture import ScenarioMixtureEnv

        scenarios = [load_scenario(s, **overrides) for s in scenario]
        env = ScenarioMixtureEnv(scenarios, num_envs, device=device, seed=seed, spare_plumes=spare_plumes)
    else:
        sc = load_scenario(scenario, **overrides)
        k = sc.vehicles_per_plume
        if num_envs < 1 or num_envs % k:
            raise ValueError(f"num_envs={num_envs} must be a positive multiple of vehicles_per_plume={k}")
        env = PlumeTracingEnv(
            sc, num_plumes=num_envs // k, vehicles_per_plume=k, device=device, seed=seed, spare_plumes=spare_plumes
        )
    if transforms:
        from plume_rl.transforms import standard_transforms

        return standard_transforms(env)
    return env
