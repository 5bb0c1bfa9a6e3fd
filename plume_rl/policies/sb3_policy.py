"""A Stable-Baselines3 model as a plume-rl policy: ``plume-rl evaluate model.zip`` (needs the ``sb3`` extra).

A model trained on :class:`~plume_rl.envs.sb3.PlumeVecEnv` (or on the Gymnasium envs) is saved by SB3 as a ``.zip``
holding its policy class, spaces, keyword arguments and weights. :func:`load_sb3_policy` rebuilds the policy network
alone (no algorithm, no optimiser) and wraps it as a TensorDict module that writes ``action``, so the evaluation
protocol runs it like any other policy: on ``observation`` (the paper's features, for a ``Box`` observation space) or
on the raw readings (for a ``Dict`` space). Actions are the policy's deterministic ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["SB3Policy", "load_sb3_policy"]

#: The raw observation keys, in the order of the Gymnasium envs' observation dict.
_RAW_KEYS = ("position", "heading", "flow", "concentration", "detection", "time")


class SB3Policy(TensorDictModuleBase):
    """An SB3 policy network (``BasePolicy``) reading the env's tensordict and writing ``action`` ``(B, 1)`` (rad).

    Args:
        policy: The SB3 policy (e.g. an ``ActorCriticPolicy``), with the observation space it was trained on.
    """

    out_keys = ["action"]

    def __init__(self, policy: Any) -> None:
        super().__init__()
        self.policy = policy
        self.features = isinstance(policy.observation_space, spaces.Box)
        self.in_keys = ["observation"] if self.features else list(_RAW_KEYS)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the policy's deterministic heading for every row."""
        if self.features:
            obs: Any = tensordict.get("observation").detach().cpu().numpy().astype(np.float32)
        else:
            obs = {k: tensordict.get(k).detach().cpu().numpy().astype(np.float32) for k in _RAW_KEYS}
        action, _ = self.policy.predict(obs, deterministic=True)
        tensordict.set("action", torch.as_tensor(action, dtype=torch.float32).reshape(-1, 1).to(tensordict.device))
        return tensordict


def load_sb3_policy(path: str | Path) -> SB3Policy:
    """Rebuilds the policy network of an SB3 model file (``model.save(path)``) on the CPU.

    Raises:
        ImportError: Without Stable-Baselines3.
        ValueError: If the file is not an SB3 model, or its action space is not the heading ``Box`` ``(1,)``.
    """
    try:
        from stable_baselines3.common.save_util import load_from_zip_file
    except ImportError as e:
        raise ImportError(f'{path}: an SB3 model needs Stable-Baselines3: pip install "plume-rl[sb3]" ({e})') from e
    try:
        data, params, _ = load_from_zip_file(path, device="cpu")
    except Exception as e:  # noqa: BLE001 - a zip of something else: say what the file should be
        raise ValueError(f"{path}: not a Stable-Baselines3 model file ({type(e).__name__}: {e})") from e
    if not data or "policy_class" not in data or not params or "policy" not in params:
        raise ValueError(f"{path}: not a Stable-Baselines3 model file (no policy class or weights)")
    action_space = data["action_space"]
    if not isinstance(action_space, spaces.Box) or action_space.shape != (1,):
        raise ValueError(f"{path}: the policy's action space is {action_space}, not the heading Box of shape (1,)")
    policy = data["policy_class"](
        observation_space=data["observation_space"],
        action_space=action_space,
        lr_schedule=lambda _: 0.0,
        **data.get("policy_kwargs", {}),
    )
    policy.load_state_dict(params["policy"])
    policy.set_training_mode(False)
    return SB3Policy(policy)
