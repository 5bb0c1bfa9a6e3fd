"""Several scenarios in one batched env: domain randomisation over a list of scenarios (a scenario ladder).

:class:`ScenarioMixtureEnv` splits its ``B`` vehicles into equal blocks, one :class:`PlumeTracingEnv` per scenario,
and steps them as one env with the same specs. Every batch the learner sees therefore holds episodes of every
scenario in equal shares; a row keeps its scenario for the whole run (the draw is by row, not by episode, so that
each block keeps its own spare-plume pool). ``make_env(["paper", "turbulent"], 32)`` builds one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from plume_rl.envs.plume_tracing import PlumeTracingEnv, plume_tracing_specs
from plume_rl.envs.scenario import Scenario

__all__ = ["SHARED_KEYS", "ScenarioMixtureEnv", "check_mixture"]

#: What the scenarios of a mixture must agree on: the vehicle, the detection and the time step are the policy's
#: contract, and the shared region bounds every block alike.
SHARED_KEYS: tuple[str, ...] = ("region", "dt", "vehicle_speed", "sensor.threshold")


def _value(sc: Scenario, key: str) -> Any:
    obj: Any = sc
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def check_mixture(scenarios: Sequence[Scenario], num_envs: int) -> int:
    """Checks that ``scenarios`` can share an env of ``num_envs`` vehicles; returns the vehicles per scenario.

    Raises:
        ValueError: On fewer than two scenarios, a shared key that differs (named, with both values), or a
            ``num_envs`` that does not split into equal blocks of whole plumes.
    """
    if len(scenarios) < 2:
        raise ValueError(f"a scenario mixture needs two or more scenarios, got {len(scenarios)}")
    first = scenarios[0]
    for sc in scenarios[1:]:
        for key in SHARED_KEYS:
            if _value(sc, key) != _value(first, key):
                raise ValueError(
                    f"scenarios '{first.name}' and '{sc.name}' differ in {key!r} ({_value(first, key)!r} vs "
                    f"{_value(sc, key)!r}): the scenarios of a mixture must share {list(SHARED_KEYS)}"
                )
    per = num_envs // len(scenarios)
    if num_envs < 1 or per * len(scenarios) != num_envs:
        raise ValueError(f"num_envs={num_envs} must be a positive multiple of the {len(scenarios)} scenarios")
    for sc in scenarios:
        if per % sc.vehicles_per_plume:
            raise ValueError(
                f"num_envs / {len(scenarios)} = {per} vehicles per scenario must be a multiple of "
                f"'{sc.name}'s vehicles_per_plume={sc.vehicles_per_plume}"
            )
    return per


class ScenarioMixtureEnv(EnvBase):
    """``B`` vehicles on ``S`` scenarios, ``B / S`` each, as one batched env.

    Rows ``i B/S`` to ``(i + 1) B/S - 1`` run scenario ``i``. The specs are :class:`PlumeTracingEnv`'s; the
    standard observation stack normalises each row by its own scenario (:attr:`row_scenarios`). :attr:`scenario`
    is the first one (the shared keys are the same in all).

    Args:
        scenarios: Two or more :class:`Scenario` s that agree on :data:`SHARED_KEYS`.
        num_envs: Vehicles ``B``: a multiple of ``S``, each block a multiple of its ``vehicles_per_plume``.
        device: Torch device.
        seed: Seed; block ``i`` is seeded from it and ``i``. ``None`` seeds every block from the OS.
        spare_plumes: Spare plumes of each block (see :class:`PlumeTracingEnv`).

    Raises:
        ValueError: On fewer than two scenarios, a shared key that differs (named, with both values), or a
            ``num_envs`` that does not split.
    """

    def __init__(
        self,
        scenarios: Sequence[Scenario],
        num_envs: int,
        *,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        spare_plumes: int | None = None,
    ) -> None:
        scenarios = list(scenarios)
        per = check_mixture(scenarios, num_envs)
        first = scenarios[0]
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.scenarios = scenarios
        self.scenario = first
        self.blocks = [
            PlumeTracingEnv(
                sc,
                num_plumes=per // sc.vehicles_per_plume,
                vehicles_per_plume=sc.vehicles_per_plume,
                device=device,
                spare_plumes=spare_plumes,
            )
            for sc in scenarios
        ]
        self._per = per
        self._set_seed(seed)
        specs = plume_tracing_specs(num_envs, self.device)
        self.observation_spec, self.state_spec = specs["observation"], specs["state"]
        self.action_spec, self.reward_spec, self.full_done_spec = specs["action"], specs["reward"], specs["done"]

    @property
    def row_scenarios(self) -> list[Scenario]:
        """The scenario of each row, ``B`` entries."""
        return [sc for sc in self.scenarios for _ in range(self._per)]

    @property
    def rng(self) -> torch.Generator:
        """The first block's generator: where draws for the whole env come from (e.g. collector workers' seeds)."""
        return self.blocks[0].rng

    @property
    def generators(self) -> dict[str, torch.Generator]:
        """Every block's generator, for checkpoints: ``env`` (block 0, as a single env's), ``env.1``, ``env.2``, ..."""
        return {("env" if i == 0 else f"env.{i}"): env.rng for i, env in enumerate(self.blocks)}

    def _split(self, td: TensorDictBase | None) -> list[TensorDictBase | None]:
        if td is None:
            return [None] * len(self.blocks)
        return [td[i * self._per : (i + 1) * self._per] for i in range(len(self.blocks))]

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        parts = self._split(tensordict)
        return torch.cat([env._step(part) for env, part in zip(self.blocks, parts, strict=True)], dim=0)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs: Any) -> TensorDictBase:
        parts = self._split(tensordict)
        return torch.cat([env._reset(part) for env, part in zip(self.blocks, parts, strict=True)], dim=0)

    def _set_seed(self, seed: int | None) -> None:
        for i, env in enumerate(self.blocks):
            env._set_seed(None if seed is None else int(seed) * 1_000_003 + i)

    def concentration_at(self, points: torch.Tensor) -> torch.Tensor:
        """Noise-free concentration of every block's plumes at ``points`` ``(P, N, 2)`` (m), shape ``(P, N)``."""
        return self._per_plume(points, "concentration_at")

    def flow_at(self, points: torch.Tensor) -> torch.Tensor:
        """Noise-free flow of every block's plumes at ``points`` ``(P, N, 2)`` (m), shape ``(P, N, 2)`` (m/s)."""
        return self._per_plume(points, "flow_at")

    def _per_plume(self, points: torch.Tensor, query: str) -> torch.Tensor:
        out, start = [], 0
        for env in self.blocks:
            out.append(getattr(env, query)(points[start : start + env.num_plumes]))
            start += env.num_plumes
        return torch.cat(out, dim=0)
