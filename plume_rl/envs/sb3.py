"""A Stable-Baselines3 ``VecEnv`` over the batched simulator (needs the ``sb3`` extra).

Stable-Baselines3 has its own vector-env API (``step_async``/``step_wait``, a list of info dicts, the final
observation in ``info["terminal_observation"]``). :class:`PlumeVecEnv` gives it that API over
:class:`~plume_rl.envs.gym_vector.PlumeTracingVectorEnv` in ``"same_step"`` autoreset mode, so every vehicle steps in
one batched TorchRL env::

    from stable_baselines3 import PPO
    from plume_rl.envs.sb3 import PlumeVecEnv

    env = PlumeVecEnv(64, "paper", observation="features", seed=0)
    model = PPO("MlpPolicy", env, n_steps=64).learn(10_000)

``observation="features"`` (the paper's 9 features, a ``Box``) suits ``"MlpPolicy"``; the raw readings are a
``Dict`` space, for ``"MultiInputPolicy"``. Wrap it in SB3's ``VecMonitor`` for episode returns and lengths.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

try:
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as e:  # pragma: no cover - exercised where the extra is missing
    raise ImportError('plume_rl.envs.sb3 needs Stable-Baselines3: pip install "plume-rl[sb3]"') from e

from plume_rl.envs.gym_vector import PlumeTracingVectorEnv
from plume_rl.envs.scenario import Scenario

__all__ = ["PlumeVecEnv"]


class PlumeVecEnv(VecEnv):
    """``num_envs`` AUVs, one plume each, as a Stable-Baselines3 ``VecEnv``.

    ``dones`` is ``terminated | truncated``; for a sub-env whose episode ended, ``infos[i]`` holds
    ``terminal_observation`` and ``TimeLimit.truncated`` (true when the episode hit ``max_steps``), as SB3's
    ``DummyVecEnv`` does, plus ``outcome`` (``"found"``, ``"lost"``, ``"out"``, ``"timeout"``, else ``"running"``) and
    ``source`` in every step.

    Args:
        num_envs: Vehicles.
        scenario: A built-in scenario name, a YAML path or a :class:`Scenario`.
        seed: Seed until the first ``seed()`` call; ``None`` draws one from the OS.
        device: Torch device of the batched env.
        observation: ``"features"`` (default: a ``Box`` for ``"MlpPolicy"``) or ``"raw"`` (a ``Dict``).
        fused: The plume kernels, as :class:`~plume_rl.envs.gym_vector.PlumeTracingVectorEnv` takes them (``None``:
            fused loops when Numba is installed and the device is the CPU).
        **overrides: Scenario values to replace, e.g. ``max_steps=200``.
    """

    def __init__(
        self,
        num_envs: int,
        scenario: str | os.PathLike | Scenario = "paper",
        *,
        seed: int | None = None,
        device: str = "cpu",
        observation: str = "features",
        fused: bool | None = None,
        **overrides: Any,
    ) -> None:
        self.venv = PlumeTracingVectorEnv(
            num_envs,
            scenario,
            seed=seed,
            device=device,
            observation=observation,  # type: ignore[arg-type]
            fused=fused,
            autoreset_mode="same_step",
            **overrides,
        )
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> Any:
        """Resets every sub-env; a seed given to ``seed()`` since the last reset is used (the first one only)."""
        seed = next((s for s in self._seeds if s is not None), None) if self._seeds else None
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Stores the headings ``(N, 1)`` for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> tuple[Any, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Steps every sub-env; ended ones start afresh in the same step (their last observation is in ``infos``)."""
        if self._actions is None:
            raise RuntimeError("step_async() must come before step_wait()")
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [
            {"outcome": str(info["outcome"][i]), "source": info["source"][i]} for i in range(self.num_envs)
        ]
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = info["final_obs"][i]
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            infos[i]["outcome"] = str(info["final_info"][i]["outcome"])
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        """Closes the vector env."""
        self.venv.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """The attribute of the vector env, once per sub-env (the sub-envs share one simulator)."""
        return [getattr(self.venv, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """Refused: the sub-envs share one simulator, so no attribute is a single sub-env's."""
        raise AttributeError(f"PlumeVecEnv cannot set {attr_name!r} on single sub-envs (they share one simulator)")

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        """Calls a method of the vector env once, and returns its result for each requested sub-env."""
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        """No sub-env is wrapped (there are no per-sub-env Gymnasium envs)."""
        return [False] * len(self._indices(indices))

    def _indices(self, indices: None | int | Sequence[int]) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices
