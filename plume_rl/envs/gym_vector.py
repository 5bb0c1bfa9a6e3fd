"""A Gymnasium vector env over the batched simulator: ``N`` vehicles in one :class:`PlumeTracingEnv`.

``gymnasium.make_vec`` builds it (``import plume_rl`` registers it as the vector entry point of
:data:`~plume_rl.envs.gym.ENV_ID`)::

    import gymnasium
    import plume_rl

    envs = gymnasium.make_vec("plume_rl/PlumeTracing-v0", num_envs=1024, vectorization_mode="vector_entry_point")
    obs, info = envs.reset(seed=0)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())

One batched TorchRL env steps every vehicle at once, instead of ``N`` single envs one after the other (Gymnasium's
``"sync"`` mode) or in ``N`` processes (``"async"``); ``benchmarks/gym_vector.py`` measures the difference. Being
the throughput path, it runs the plume as fused Numba loops (``plume.fused``) whenever Numba is installed (the
``fast`` extra) and the device is the CPU, unless told otherwise (``fused=False``).
"""

from __future__ import annotations

import os
from typing import Any, Literal

import gymnasium
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from tensordict import TensorDict

from plume_rl.envs.factory import make_env
from plume_rl.envs.gym import _to_numpy, check_observation, load_gym_scenario, observation_space, observations
from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.envs.scenario import Scenario
from plume_rl.physics import fused as fused_loops

__all__ = ["PlumeTracingVectorEnv"]

_MODES = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP}


class PlumeTracingVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` AUVs, each tracing its own plume, as one Gymnasium vector env with NumPy data.

    Each sub-env is one row of a batched :class:`~plume_rl.envs.PlumeTracingEnv` (one vehicle per plume, as
    :class:`~plume_rl.envs.gym.PlumeTracingGymEnv`); observations, actions and spaces are those of the single env with
    a leading batch dimension. ``info`` holds ``source`` ``(N, 2)`` and ``outcome`` ``(N,)`` (strings), each with its
    ``_``-prefixed mask, as Gymnasium's vector envs do. ``metadata["plume_core"]`` says which plume kernels run
    (``"fused"`` or ``"eager"``).

    **Autoreset** follows Gymnasium 1.x (``metadata["autoreset_mode"]``):

    * ``"next_step"`` (default, Gymnasium's default): a sub-env whose episode ended is reset on the *next* ``step``,
      which ignores its action and returns its first observation with reward 0 and no termination or truncation.
      ``reset(options={"reset_mask": mask})`` resets the rows of ``mask`` only.
    * ``"same_step"``: a sub-env is reset in the step that ends its episode; that step returns the new episode's first
      observation, and the final one in ``info["final_obs"]`` (``info["final_info"]`` for the final info), masked by
      ``info["_final_obs"]`` (what Stable-Baselines3 expects of a ``VecEnv``).

    Seeding: ``reset(seed=s)`` rebuilds the batched env seeded with ``s`` (one generator draws every sub-env's plume
    and start, so a list of seeds is refused); ``reset()`` continues the stream.

    Args:
        num_envs: Vehicles ``N`` (one plume each).
        scenario: A built-in scenario name, a YAML path or a :class:`Scenario`.
        seed: Seed of the batched env until the first seeded ``reset``; ``None`` draws one from the OS.
        device: Torch device of the batched env.
        observation: ``"raw"`` (a dict of the readings) or ``"features"`` (the paper's 9 features).
        fused: Whether the plume runs as fused Numba loops (``plume.fused``: ~5x the eager kernels' speed at one
            plume per vehicle; another random stream with the same statistics). ``None`` (default): as a
            ``plume={"fused": ...}`` override says if one is given, else fused when Numba is installed and the
            device is the CPU. ``True`` without Numba is an ``ImportError``.
        autoreset_mode: ``"next_step"`` or ``"same_step"`` (see above).
        render_mode: Only ``None``.
        **overrides: Scenario values to replace, e.g. ``max_steps=200``.

    Raises:
        TypeError: On an unknown keyword (neither an argument nor a scenario key).
        ValueError: On a bad ``num_envs``, ``observation``, ``autoreset_mode`` or ``render_mode``, or a ``fused``
            that contradicts a ``plume={"fused": ...}`` override.
    """

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str | os.PathLike | Scenario = "paper",
        *,
        seed: int | None = None,
        device: str = "cpu",
        observation: Literal["raw", "features"] = "raw",
        fused: bool | None = None,
        autoreset_mode: Literal["next_step", "same_step"] = "next_step",
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError(f"PlumeTracingVectorEnv supports render_mode=None only, got {render_mode!r}")
        if autoreset_mode not in _MODES:
            raise ValueError(f"autoreset_mode must be one of {sorted(_MODES)}, got {autoreset_mode!r}")
        overrides = _with_plume_core(overrides, fused, device)
        self.scenario = load_gym_scenario(type(self).__name__, scenario, overrides)
        self.observation = check_observation(observation)
        self.num_envs = num_envs
        self.render_mode = None
        self.metadata = {
            "render_modes": [],
            "autoreset_mode": _MODES[autoreset_mode],
            "plume_core": "fused" if self.scenario.plume.fused and torch.device(device).type == "cpu" else "eager",
        }
        self._device = device
        self.single_observation_space = observation_space(self.scenario, self.observation)
        self.single_action_space = gymnasium.spaces.Box(-np.pi, np.pi, shape=(1,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.torchrl_env = self._build(seed)
        self._state: TensorDict | None = None  # the batched env's last output: what the next step reads
        self._pending = np.zeros(num_envs, dtype=bool)  # next_step mode: rows whose episode ended in the last step

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Resets every sub-env, or those of ``options["reset_mask"]`` (``(N,)`` bool); ``seed`` rebuilds the env."""
        if isinstance(seed, list | tuple):
            raise ValueError(
                "PlumeTracingVectorEnv takes one integer seed: one generator draws every sub-env's plume and start"
            )
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"PlumeTracingVectorEnv.reset takes only the option 'reset_mask', got {sorted(options)}")
        super().reset(seed=seed)
        if seed is not None:
            self.torchrl_env = self._build(seed)
            self._state = None
        if mask is None or self._state is None:
            if mask is not None and not np.asarray(mask, dtype=bool).all():
                raise ValueError("reset(options={'reset_mask': ...}) needs a full reset first")
            td = self.torchrl_env.reset()
            self._pending[:] = False
        else:
            rows = self._mask(mask, "reset_mask")
            td = self.torchrl_env.reset(self._state.clone(recurse=False).set("_reset", self._column(rows)))
            self._pending &= ~rows
        self._state = td
        return observations(td, self.observation), self._info(td)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Holds each sub-env's heading (rad), ``actions`` of shape ``(N, 1)`` (or ``(N,)``), for one step."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float32)
        if a.size != self.num_envs:
            raise ValueError(f"actions must be one heading per sub-env, shape ({self.num_envs}, 1), got {a.shape}")
        a = a.reshape(self.num_envs, 1).copy()
        a[self._pending] = 0.0  # next_step mode: these rows are reset instead; their actions are ignored
        td = self._state.clone(recurse=False).set("action", torch.from_numpy(a).to(self.torchrl_env.device))
        if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP:
            return self._step_same(td)
        out = self.torchrl_env.step(td)["next"]
        reward, terminated, truncated = _transition(out)
        if self._pending.any():  # the rows that ended last step start their next episode instead
            out = self.torchrl_env.reset(out.clone(recurse=False).set("_reset", self._column(self._pending)))
            reward[self._pending], terminated[self._pending], truncated[self._pending] = 0.0, False, False
        self._state = out
        self._pending = terminated | truncated
        return observations(out, self.observation), reward, terminated, truncated, self._info(out)

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release."""

    # ------------------------------------------------------------------ helpers
    def _step_same(self, td: TensorDict) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        stepped, root = self.torchrl_env.step_and_maybe_reset(td)
        out = stepped["next"]
        reward, terminated, truncated = _transition(out)
        info = self._info(root)
        done = terminated | truncated
        if done.any():
            final, final_info = observations(out, self.observation), self._info(out)
            info["final_obs"] = np.full(self.num_envs, None, dtype=object)
            info["final_info"] = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                info["final_obs"][i] = _row(final, i)
                info["final_info"][i] = {"source": final_info["source"][i], "outcome": final_info["outcome"][i]}
            info["_final_obs"], info["_final_info"] = done, done.copy()
        self._state = root
        return observations(root, self.observation), reward, terminated, truncated, info

    def _build(self, seed: int | None) -> Any:
        return make_env(
            self.scenario,
            self.num_envs,
            seed=seed,
            device=self._device,
            transforms=self.observation == "features",
        )

    def _mask(self, mask: Any, name: str) -> np.ndarray:
        m = np.asarray(mask)
        if m.dtype != bool or m.shape != (self.num_envs,):
            raise ValueError(f"{name} must be a bool array of shape ({self.num_envs},), got {m.dtype} {m.shape}")
        return m

    def _column(self, rows: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(rows.copy()).reshape(-1, 1).to(self.torchrl_env.device)

    def _info(self, td: TensorDict) -> dict[str, Any]:
        outcome = np.array([OUTCOMES[i] for i in td["outcome"].reshape(-1).tolist()])
        every = np.ones(self.num_envs, dtype=bool)
        return {"source": _to_numpy(td["truth", "source"]), "outcome": outcome, "_source": every, "_outcome": every}


def _with_plume_core(overrides: dict[str, Any], fused: bool | None, device: str) -> dict[str, Any]:
    """``overrides`` with ``plume.fused`` set from the ``fused`` argument (see :class:`PlumeTracingVectorEnv`)."""
    plume = overrides.get("plume")
    given = plume.get("fused") if isinstance(plume, dict) else None
    if fused is not None and given is not None and bool(given) != bool(fused):
        raise ValueError(f"fused={fused!r} contradicts the override plume={{'fused': {given!r}}}: give one of them")
    if fused is None:
        fused = given if given is not None else fused_loops.AVAILABLE and torch.device(device).type == "cpu"
    if fused and not fused_loops.AVAILABLE:
        raise ImportError("fused=True needs Numba: pip install 'plume-rl[fast]'")
    if not isinstance(plume, dict | None):
        return overrides  # a malformed plume override: load_scenario names it
    return {**overrides, "plume": {**(plume or {}), "fused": bool(fused)}}


def _transition(out: TensorDict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A step's ``reward`` (float64), ``terminated`` and ``truncated`` (bool), each ``(N,)``: copies, safe to edit."""
    reward = out["reward"].detach().reshape(-1).to("cpu", torch.float64).numpy().copy()
    terminated, truncated = (out[k].reshape(-1).cpu().numpy().copy() for k in ("terminated", "truncated"))
    return reward, terminated, truncated


def _row(obs: Any, i: int) -> Any:
    return {k: v[i] for k, v in obs.items()} if isinstance(obs, dict) else obs[i]
