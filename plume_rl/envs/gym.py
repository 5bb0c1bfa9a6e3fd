"""A single, NumPy-typed Gymnasium view of :class:`~plume_rl.envs.plume_tracing.PlumeTracingEnv`.

``import plume_rl`` registers it (see :func:`register_gym_envs`)::

    import gymnasium
    import plume_rl

    env = gymnasium.make("plume_rl/PlumeTracing-v0", scenario="steady", seed=0, max_steps=300)
    obs, info = env.reset(seed=1)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

The TorchRL env is the fast, batched path; this wrapper runs one vehicle on one plume for libraries that expect the
Gymnasium API. For many vehicles, ``gymnasium.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point")``
gives :class:`~plume_rl.envs.gym_vector.PlumeTracingVectorEnv`, a Gymnasium vector env over the batched simulator.

``observation="features"`` gives the paper's observation vector instead of the raw readings: the 9 entries of
:data:`~plume_rl.transforms.OBSERVATION_FEATURES` (flow, course, time since detection, last action, log
concentration, detection), scaled as by :func:`~plume_rl.transforms.standard_transforms`, which computes them.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Literal

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict

from plume_rl.envs.factory import make_env
from plume_rl.envs.plume_tracing import OUTCOMES
from plume_rl.envs.scenario import Scenario, load_scenario
from plume_rl.registration import ENV_ID, register_gym_envs
from plume_rl.transforms import OBSERVATION_FEATURES

__all__ = ["ENV_ID", "OBSERVATIONS", "PlumeTracingGymEnv", "register_gym_envs"]

#: The observation kinds: the raw readings (a dict) or the paper's feature vector.
OBSERVATIONS: tuple[str, ...] = ("raw", "features")


#: Observation keys, in the order of the observation dict.
OBS_KEYS: tuple[str, ...] = ("position", "heading", "flow", "concentration", "detection", "time")


class PlumeTracingGymEnv(gymnasium.Env):
    """One AUV tracing one plume, with the Gymnasium API and NumPy data.

    Wraps a :class:`PlumeTracingEnv` with a single vehicle (``num_envs=1``). Observations are a dict of ``float32``
    arrays (the keys and meaning of the TorchRL env, without the batch dimension):

    =================  =====  ==========================================================================
    key                shape  bounds
    =================  =====  ==========================================================================
    ``position``       (2,)   the region grown by one step (a vehicle that leaves it ends the episode)
    ``heading``        (1,)   ``[-π, π]``
    ``flow``           (2,)   unbounded
    ``concentration``  (1,)   ``[0, ∞)``
    ``detection``      (1,)   ``[0, 1]`` (0.0 or 1.0)
    ``time``           (1,)   ``[0, max_steps · dt]``
    =================  =====  ==========================================================================

    The action is the heading, ``Box(-π, π, (1,), float32)``. ``info`` holds ``source`` (the source position, ground
    truth for evaluation, not for policies) and ``outcome``, one of :data:`OUTCOMES` (``"running"`` until the episode
    ends, then ``"found"``, ``"lost"``, ``"out"`` or ``"timeout"``).

    The env truncates itself after the scenario's ``max_steps`` (outcome ``timeout``); ``spec.max_episode_steps``
    reports that number, and :func:`register_gym_envs` registers no ``TimeLimit``. Change the limit with the scenario
    override ``max_steps=...`` rather than ``gymnasium.make(..., max_episode_steps=...)``.

    Seeding: ``reset(seed=s)`` replaces :attr:`torchrl_env` by a fresh one seeded with ``s`` (so the plume is drawn
    afresh and the episode depends only on ``s``; the old env would hand over a spare plume drawn before the seed);
    ``reset()`` continues the current random stream and takes the spare plume simulated during the previous episode,
    so it is fast. The constructor's ``seed`` only matters while no ``reset`` has been given a seed.

    With ``observation="features"`` the observation is instead one ``Box(-inf, inf, (9,), float32)`` vector, the
    paper's features (see the module docstring).

    Args:
        scenario: A built-in scenario name, a YAML path or a :class:`Scenario`.
        seed: Seed of the TorchRL env's generator until the first seeded ``reset``; ``None`` draws one.
        render_mode: Only ``None`` (rendering lives elsewhere in the package).
        device: Torch device of the underlying env.
        observation: ``"raw"`` (the dict above) or ``"features"`` (the paper's feature vector).
        **overrides: Scenario values to replace, e.g. ``max_steps=200`` or ``flow={"speed": 0.5}``.

    Raises:
        TypeError: On a keyword that is neither an argument nor a scenario key (as Python does for an unknown
            keyword; ``torchrl.envs.GymEnv`` relies on it to drop its ``frameskip``).
    """

    metadata: dict[str, Any] = {"render_modes": []}
    #: The wrapped single-vehicle TorchRL env, transformed for ``observation="features"`` (replaced on every seeded
    #: ``reset``).
    torchrl_env: Any

    def __init__(
        self,
        scenario: str | os.PathLike | Scenario = "paper",
        *,
        seed: int | None = None,
        render_mode: str | None = None,
        device: str = "cpu",
        observation: Literal["raw", "features"] = "raw",
        **overrides: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"PlumeTracingGymEnv supports render_mode=None only, got {render_mode!r}")
        self.render_mode = None
        self.scenario = load_gym_scenario(type(self).__name__, scenario, overrides)
        self.observation = check_observation(observation)
        self._device = device
        self._spec: Any = None
        self._state: TensorDict | None = None  # the TorchRL env's last output: the vehicle state the next step reads
        self.torchrl_env = self._build(seed)
        self.max_episode_steps: int = self.scenario.max_steps
        self.observation_space = observation_space(self.scenario, self.observation)
        self.action_space = spaces.Box(-np.pi, np.pi, shape=(1,), dtype=np.float32)

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Starts an episode; ``seed`` redraws everything from that seed (see the class docstring)."""
        super().reset(seed=seed)
        if options:
            raise ValueError(f"PlumeTracingGymEnv.reset takes no options, got {sorted(options)}")
        if seed is not None:
            # A fresh TorchRL env: its generator is seeded and it holds no plume or spare yet, so the episode
            # depends on ``seed`` alone. (``set_seed`` on the old env would not do: its next reset hands over the
            # spare plume drawn before the seed.)
            self.torchrl_env = self._build(seed)
        td = self.torchrl_env.reset()
        self._state = td
        return self._obs(td), self._info(td)

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Holds the heading ``action`` (rad) for one step."""
        a = np.asarray(action, dtype=np.float32)
        if a.size != 1:
            raise ValueError(f"the action is one heading (shape (1,)), got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"the action must be finite, got {a.reshape(-1)[0]!r}")
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        act = torch.as_tensor(a.reshape(1, 1).copy(), device=self.torchrl_env.device)
        td = self.torchrl_env.step(self._state.clone(recurse=False).set("action", act))
        nxt = td["next"]
        self._state = nxt
        terminated = bool(nxt["terminated"].item())
        truncated = bool(nxt["truncated"].item())
        return self._obs(nxt), float(nxt["reward"].item()), terminated, truncated, self._info(nxt)

    def render(self) -> None:
        """No rendering (``render_mode`` is always ``None``)."""
        return None

    def close(self) -> None:
        """Nothing to release; safe to call more than once."""

    # ------------------------------------------------------------------ spec: report the env's own time limit
    @property
    def spec(self) -> Any:
        """The :class:`~gymnasium.envs.registration.EnvSpec`, with ``max_episode_steps`` = the scenario's."""
        return self._spec

    @spec.setter
    def spec(self, value: Any) -> None:
        if value is not None and value.max_episode_steps is None:
            value = dataclasses.replace(value, max_episode_steps=self.scenario.max_steps)
        self._spec = value

    # ------------------------------------------------------------------ helpers
    def _build(self, seed: int | None) -> Any:
        return make_env(self.scenario, 1, seed=seed, device=self._device, transforms=self.observation == "features")

    def _obs(self, td: TensorDict) -> Any:
        obs = observations(td, self.observation)
        return {k: v[0] for k, v in obs.items()} if isinstance(obs, dict) else obs[0]

    @staticmethod
    def _info(td: TensorDict) -> dict[str, Any]:
        return {
            "source": _to_numpy(td["truth", "source"][0]),
            "outcome": OUTCOMES[int(td["outcome"].item())],
        }


def load_gym_scenario(owner: str, scenario: str | os.PathLike | Scenario, overrides: dict[str, Any]) -> Scenario:
    """The scenario of a Gymnasium env, one vehicle per plume; an unknown keyword is a ``TypeError`` naming it."""
    known = {f.name for f in dataclasses.fields(Scenario)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(
            f"{owner}.__init__() got an unexpected keyword argument {unknown[0]!r} (neither an argument nor a "
            f"scenario key; scenario keys: {sorted(known)})"
        )
    sc = load_scenario(scenario, **overrides)
    return sc if sc.vehicles_per_plume == 1 else load_scenario(sc, vehicles_per_plume=1)


def check_observation(observation: str) -> str:
    """``observation`` if it is one of :data:`OBSERVATIONS`, else a ``ValueError`` listing them."""
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation must be one of {list(OBSERVATIONS)}, got {observation!r}")
    return observation


def observations(td: TensorDict, observation: str) -> dict[str, np.ndarray] | np.ndarray:
    """The batch's observations as float32 NumPy arrays ``(B, ...)``: a dict of the raw readings, or the features."""
    if observation == "features":
        return _to_numpy(td["observation"])
    return {k: _to_numpy(td[k]) for k in OBS_KEYS}


def _to_numpy(t: torch.Tensor) -> np.ndarray:
    """A float32 copy (never a view of env memory, so callers may keep or modify it)."""
    return t.detach().to("cpu", torch.float32).numpy().copy()


def observation_space(sc: Scenario, observation: str = "raw") -> spaces.Space:
    """The observation space of one vehicle: the raw readings' dict, or the ``(9,)`` feature vector."""
    if observation == "features":
        width = sum(w for _, w in OBSERVATION_FEATURES)
        return spaces.Box(-np.inf, np.inf, shape=(width,), dtype=np.float32)
    return _raw_space(sc)


def _raw_space(sc: Scenario) -> spaces.Dict:
    """Observation bounds: those of the TorchRL specs, made finite where the dynamics bound them."""
    r = sc.rect
    # After a step the vehicle is at most one step outside the region, and then the episode ends ("out"); starts
    # are clipped into the region less ``start.margin``. The slack covers float32 rounding.
    reach = sc.vehicle_speed * sc.dt * 1.001 + max(0.0, -sc.start.margin) + 1e-3
    pos_lo = np.array([r.x_min - reach, r.y_min - reach], dtype=np.float32)
    pos_hi = np.array([r.x_max + reach, r.y_max + reach], dtype=np.float32)
    t_max = sc.max_steps * sc.dt * (1 + 1e-5) + 1e-3
    f32 = np.float32
    return spaces.Dict(
        {
            "position": spaces.Box(pos_lo, pos_hi, shape=(2,), dtype=f32),
            "heading": spaces.Box(-math.pi, math.pi, shape=(1,), dtype=f32),
            "flow": spaces.Box(-np.inf, np.inf, shape=(2,), dtype=f32),
            "concentration": spaces.Box(0.0, np.inf, shape=(1,), dtype=f32),
            "detection": spaces.Box(0.0, 1.0, shape=(1,), dtype=f32),
            "time": spaces.Box(0.0, t_max, shape=(1,), dtype=f32),
        }
    )
