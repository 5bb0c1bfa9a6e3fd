"""MLP factories: a deterministic actor and a Q-function (DDPG), a state-value function and a Gaussian actor (PPO).

Every factory returns a TorchRL / TensorDict module that reads and writes tensordict entries, so a recipe only picks
the factory and its sizes. Actors write ``action``, the heading (rad) in ``[-π, π]``, in an action frame
(:mod:`plume_rl.modules.frames`); critics write ``state_action_value`` (Q, from the observation and ``action``) and
value networks ``state_value`` (V, for PPO). The MLP layers here are those of the LSTM factories' heads
(:mod:`plume_rl.modules.lstm`) and of the TD3 critic (:mod:`plume_rl.modules.critics`) too.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import (
    AddStateIndependentNormalScale,
    NormalParamExtractor,
    TensorDictModule,
    TensorDictSequential,
)
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, ValueOperator

from plume_rl.modules.frames import (
    ACTION_KEY,
    Keys,
    _action_input,
    _check_heading_output,
    _heading_output,
    _keys,
    _probabilistic,
    init_heading_output,
)

__all__ = ["mlp_actor", "mlp_critic", "mlp_gaussian_actor", "mlp_value"]


def _mlp(in_dim: int, out_dim: int, hidden: Sequence[int], activation: type[nn.Module]) -> MLP:
    return MLP(in_features=in_dim, out_features=out_dim, num_cells=list(hidden), activation_class=activation)


class _Cat(nn.Module):
    """Concatenates its inputs along the last dimension."""

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return torch.cat(inputs, dim=-1)


class _CatThen(nn.Sequential):
    """``nn.Sequential`` over the concatenation of its inputs (so that a head can read several entries)."""

    def forward(self, *inputs: torch.Tensor):
        return super().forward(torch.cat(inputs, dim=-1) if len(inputs) > 1 else inputs[0])


def _gaussian_head(
    in_dim: int, hidden: Sequence[int], activation: type[nn.Module], scale_init: float, state_dependent_scale: bool
) -> nn.Module:
    """An MLP writing ``(loc, scale)``: a learned state-independent scale (as TorchRL's PPO), or a second head."""
    if state_dependent_scale:
        return _CatThen(_mlp(in_dim, 2, hidden, activation), NormalParamExtractor())
    return _CatThen(
        _mlp(in_dim, 1, hidden, activation),
        AddStateIndependentNormalScale(1, scale_mapping="biased_softplus_1.0", init_value=scale_init),
    )


def mlp_actor(
    obs_dim: int,
    *,
    in_key: Keys = "observation",
    hidden: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    frame: str = "absolute",
    heading_output: str = "tanh",
) -> TensorDictSequential:
    """A deterministic MLP actor (DDPG): ``action = π · tanh(MLP(obs))`` (relative to upflow in the upflow frame).

    Args:
        obs_dim: Width of the input (the sum of the ``in_key`` entries' widths, see
            :func:`~plume_rl.modules.frames.input_dim`).
        in_key: The entry read, or a list of entries, concatenated, e.g. ``["observation", "history"]`` (a tuple
            is one nested key).
        hidden: Hidden layer widths.
        activation: Hidden activation class.
        frame: ``"absolute"`` or ``"upflow"`` (see :mod:`plume_rl.modules.frames`; reads ``flow`` too).
        heading_output: ``"tanh"`` (``π · tanh`` of one output) or ``"vector"`` (``atan2`` of two: the whole circle,
            see :mod:`plume_rl.modules.frames`).

    Returns:
        A module reading ``in_key`` and writing ``action_param`` (pre-activation, 1 or 2 wide) and ``action``
        ``(*B, 1)``.
    """
    mlp = _mlp(obs_dim, _check_heading_output(heading_output), hidden, activation)
    init_heading_output(mlp, heading_output)
    net = TensorDictModule(mlp, in_keys=_keys(in_key), out_keys=["action_param"])
    return TensorDictSequential(net, *_heading_output(frame, heading_output))


def mlp_critic(
    obs_dim: int,
    *,
    in_key: Keys = "observation",
    hidden: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    action_key: NestedKey = ACTION_KEY,
    frame: str = "absolute",
) -> TensorDictSequential:
    """An MLP Q-function ``Q(obs, action)`` (DDPG).

    Args:
        obs_dim: Width of the observation input (without the action).
        in_key: The observation entry (or entries).
        hidden: Hidden layer widths.
        activation: Hidden activation class.
        action_key: The action entry (width 1).
        frame: ``"absolute"`` (the heading as it is) or ``"upflow"`` (``(cos, sin)`` of the heading relative to the
            upflow direction).

    Returns:
        A module reading ``(*in_key, action)`` and writing ``state_action_value`` ``(*B, 1)``.
    """
    pre, action_in, width = _action_input(frame, action_key, "critic")
    keys = [*_keys(in_key), action_in]
    value = ValueOperator(_mlp(obs_dim + width, 1, hidden, activation), in_keys=keys, out_keys=["state_action_value"])
    return TensorDictSequential(*pre, value)


def mlp_value(
    obs_dim: int,
    *,
    in_key: Keys = "observation",
    hidden: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.Tanh,
) -> ValueOperator:
    """An MLP state-value function ``V(obs)`` (PPO).

    Args:
        obs_dim: Width of the input.
        in_key: The entry (or entries) read.
        hidden: Hidden layer widths.
        activation: Hidden activation class.

    Returns:
        A ``ValueOperator`` writing ``state_value`` ``(*B, 1)``.
    """
    return ValueOperator(_mlp(obs_dim, 1, hidden, activation), in_keys=_keys(in_key), out_keys=["state_value"])


def mlp_gaussian_actor(
    obs_dim: int,
    *,
    in_key: Keys = "observation",
    hidden: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.Tanh,
    distribution: str | None = None,
    scale_init: float = 1.0,
    state_dependent_scale: bool = False,
    frame: str = "absolute",
) -> ProbabilisticActor:
    """A stochastic MLP actor (PPO).

    Args:
        obs_dim: Width of the input.
        in_key: The entry (or entries) read.
        hidden: Hidden layer widths.
        activation: Hidden activation class.
        distribution: ``"tanh_normal"`` (a ``TanhNormal`` scaled to ``[-π, π]``) or ``"normal"`` (an unbounded
            ``IndependentNormal``; the env wraps the heading); ``None``: ``tanh_normal`` in the absolute frame,
            ``normal`` in the upflow frame (which needs it).
        scale_init: Initial standard deviation (rad; of the pre-tanh Gaussian for ``tanh_normal``).
        state_dependent_scale: Predict the scale from the input instead of learning one free parameter.
        frame: ``"absolute"`` (the distribution is over the heading) or ``"upflow"`` (its mean is the measured
            upflow direction plus ``π · tanh(·)``; reads ``flow`` too). See :mod:`plume_rl.modules.frames`.

    Returns:
        A ``ProbabilisticActor`` writing ``loc``, ``scale``, ``action`` ``(*B, 1)`` and ``action_log_prob``. Under
        ``ExplorationType.DETERMINISTIC`` the action is the distribution's deterministic sample (mode / mean).
    """
    head = _gaussian_head(obs_dim, hidden, activation, scale_init, state_dependent_scale)
    module = TensorDictModule(head, in_keys=_keys(in_key), out_keys=["loc", "scale"])
    return _probabilistic(module, distribution=distribution, frame=frame)
