"""Network factories shared by the DDPG, recurrent DDPG and PPO recipes.

Every factory returns a TorchRL / TensorDict module that reads and writes tensordict entries, so a recipe only picks
the factory and its sizes. Actors write ``action``, the heading (rad) in ``[-π, π]`` (a ``π · tanh`` output layer, or
a ``TanhNormal`` scaled to ``[-π, π]``); critics write ``state_action_value`` (Q, from the observation and
``action``) and value networks ``state_value`` (V, for PPO).

The recurrent factories (the paper's LSTM-based DPG, Section V-C and VI-A) are built on
:class:`torchrl.modules.LSTMModule`: it zeroes its hidden state on the rows where ``is_init`` (written by
``InitTracker``, part of :func:`plume_rl.transforms.standard_transforms`) is set, reads its state from
``(rec_key, "h")`` / ``(rec_key, "c")`` and writes the next one to ``("next", rec_key, "h")`` /
``("next", rec_key, "c")``. Each recurrent network has its own ``rec_key`` (``actor_rec``, ``critic_rec``,
``value_rec``), so an actor and a critic never share a state. An env must carry the states: append the primers of
:func:`make_primers` to it (``for p in make_primers(actor): env.append_transform(p)``). Inside a loss, or under
``with set_recurrent_mode(True)``, the LSTMs process whole ``[B, T]`` sequences, split at every ``is_init``; each
piece starts from the state *stored* at its first step (recurrent mode does not zero it: the primer's zeros at episode
starts make this right, so keep the stored states in replay data).

**Action frame.** ``frame="absolute"`` (the paper's) makes the output layer's ``π · tanh`` the heading itself.
``frame="upflow"`` makes it the heading *relative to the upflow direction* measured at the vehicle,
``action = wrap(atan2(-u_y, -u_x) + π · tanh(·))`` (read from the raw ``flow`` entry), so that a zero pre-activation
steers upflow and casting is ±π/2; the critic then reads the action as ``(cos, sin)`` of that relative heading, which
is continuous across ±π. The stochastic actors (PPO) take the frame too: their Gaussian's mean is
``atan2(-u_y, -u_x) + π · tanh(·)``, with a ``normal`` distribution (:func:`mlp_gaussian_actor`). The action
written is always the absolute heading the env expects, so the policy file, the evaluation and the expert data are
the same in both frames.

Typical use::

    env = standard_transforms(make_env("paper", 16))
    actor = lstm_actor(9)
    critic = lstm_critic(9)
    for primer in make_primers(actor, critic):
        env.append_transform(primer)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    AddStateIndependentNormalScale,
    NormalParamExtractor,
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
)
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs import EnvBase, TensorDictPrimer
from torchrl.modules import (
    MLP,
    IndependentNormal,
    LSTMModule,
    ProbabilisticActor,
    TanhModule,
    TanhNormal,
    ValueOperator,
)

__all__ = [
    "ACTION_KEY",
    "FLOW_KEY",
    "FRAMES",
    "HEADING_HIGH",
    "HEADING_LOW",
    "input_dim",
    "lstm_actor",
    "lstm_critic",
    "lstm_gaussian_actor",
    "lstm_value",
    "make_primers",
    "mlp_actor",
    "mlp_critic",
    "mlp_gaussian_actor",
    "mlp_value",
    "q_critic",
    "QCritic",
]

#: The action entry every actor writes: the heading (rad).
ACTION_KEY = "action"
#: The raw flow reading (m/s) the upflow frame is measured from.
FLOW_KEY = "flow"
#: Action frames of the deterministic actors and critics.
FRAMES = ("absolute", "upflow")
#: Bounds of the heading written by the actors (rad).
HEADING_LOW, HEADING_HIGH = -math.pi, math.pi

#: One entry (a string, or a tuple as a nested key) or a *list* of entries, concatenated in that order.
Keys = NestedKey | list[NestedKey]


def _keys(in_key: Keys) -> list[NestedKey]:
    """One key (a string or a nested-key tuple) or a list of keys, as a list."""
    return list(in_key) if isinstance(in_key, list) else [in_key]


def input_dim(env: EnvBase, in_key: Keys = "observation") -> int:
    """The width of the input a network reading ``in_key`` (one key or several, concatenated) gets from ``env``.

    Args:
        env: The (transformed) env.
        in_key: The observation entries the network reads.

    Returns:
        The sum of the entries' last dimensions.
    """
    spec = env.observation_spec
    return sum(int(spec[k].shape[-1]) for k in _keys(in_key))


def _mlp(in_dim: int, out_dim: int, hidden: Sequence[int], activation: type[nn.Module]) -> MLP:
    return MLP(in_features=in_dim, out_features=out_dim, num_cells=list(hidden), activation_class=activation)


def _heading_tanh(in_key: NestedKey, out_key: NestedKey = ACTION_KEY) -> TanhModule:
    """Maps an unbounded pre-activation to a heading in ``[-π, π]`` (``π · tanh``)."""
    return TanhModule(in_keys=[in_key], out_keys=[out_key], low=HEADING_LOW, high=HEADING_HIGH)


def _check_frame(frame: str) -> None:
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")


def _upflow(flow: torch.Tensor) -> torch.Tensor:
    """The upflow direction ``atan2(-u_y, -u_x)`` (rad), shape ``(*B, 1)``, of flow readings ``(*B, 2)`` (m/s)."""
    return torch.atan2(-flow[..., 1:2], -flow[..., 0:1])


class _UpflowHeading(nn.Module):
    """``wrap(atan2(-u_y, -u_x) + relative)``: a heading relative to the upflow direction, made absolute (rad)."""

    def forward(self, flow: torch.Tensor, relative: torch.Tensor) -> torch.Tensor:
        heading = _upflow(flow) + relative
        return torch.atan2(torch.sin(heading), torch.cos(heading))


class _UpflowLoc(nn.Module):
    """``atan2(-u_y, -u_x) + π · tanh(raw)``: the mean heading of a Gaussian actor in the upflow frame (rad).

    Not wrapped: the Gaussian around it is not periodic, and the env wraps the heading it is given.
    """

    def forward(self, flow: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        return _upflow(flow) + math.pi * torch.tanh(raw)


class _RelativeActionFeatures(nn.Module):
    """``(cos, sin)`` of the heading relative to the upflow direction: the critic's view of the action."""

    def forward(self, flow: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        relative = action - _upflow(flow)
        return torch.cat([torch.cos(relative), torch.sin(relative)], dim=-1)


def _heading_output(frame: str) -> list[TensorDictModuleBase]:
    """The modules from ``action_param`` to ``action`` in ``frame``."""
    _check_frame(frame)
    if frame == "absolute":
        return [_heading_tanh("action_param")]
    return [
        _heading_tanh("action_param", "action_relative"),
        TensorDictModule(_UpflowHeading(), in_keys=[FLOW_KEY, "action_relative"], out_keys=[ACTION_KEY]),
    ]


def _action_input(frame: str, action_key: NestedKey, prefix: str) -> tuple[list[TensorDictModuleBase], NestedKey, int]:
    """The modules that turn ``action_key`` into the critic's action input, that input's key and its width."""
    _check_frame(frame)
    if frame == "absolute":
        return [], action_key, 1
    key = f"{prefix}_action_features"
    return [TensorDictModule(_RelativeActionFeatures(), in_keys=[FLOW_KEY, action_key], out_keys=[key])], key, 2


def _lstm(
    input_size: int, hidden_size: int, num_layers: int, in_key: NestedKey, out_key: NestedKey, rec_key: str
) -> LSTMModule:
    """An LSTMModule with its state under ``rec_key`` (``(rec_key, "h")``, ``(rec_key, "c")``)."""
    h, c = (rec_key, "h"), (rec_key, "c")
    return LSTMModule(
        input_size=input_size,
        hidden_size=hidden_size,
        num_layers=num_layers,
        in_keys=[in_key, h, c],
        out_keys=[out_key, ("next", *h), ("next", *c)],
    )


def _probabilistic(
    module: TensorDictModuleBase, *, distribution: str | None, frame: str = "absolute"
) -> ProbabilisticActor:
    """Wraps a module writing ``loc`` / ``scale`` in a ``ProbabilisticActor`` (``action``, ``action_log_prob``).

    In the upflow frame the module's ``loc`` is a pre-activation, and ``loc`` becomes the upflow direction plus
    ``π · tanh`` of it (:class:`_UpflowLoc`); the distribution is then a ``normal`` one (a ``TanhNormal`` has fixed
    bounds, which a mean that moves with the flow would cross).
    """
    _check_frame(frame)
    if distribution is None:
        distribution = "tanh_normal" if frame == "absolute" else "normal"
    if frame == "upflow":
        if distribution != "normal":
            raise ValueError(f"the upflow frame needs distribution='normal', got {distribution!r}")
        module = TensorDictSequential(
            module, TensorDictModule(_UpflowLoc(), in_keys=[FLOW_KEY, "loc"], out_keys=["loc"])
        )
    if distribution == "tanh_normal":
        dist_cls, dist_kwargs = TanhNormal, {"low": HEADING_LOW, "high": HEADING_HIGH, "tanh_loc": False}
    elif distribution == "normal":
        dist_cls, dist_kwargs = IndependentNormal, {"tanh_loc": False}
    else:
        raise ValueError(f"distribution must be 'tanh_normal' or 'normal', got {distribution!r}")
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=[ACTION_KEY],
        distribution_class=dist_cls,
        distribution_kwargs=dist_kwargs,
        return_log_prob=True,
    )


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


# --------------------------------------------------------------------------------------------------------- MLPs


def mlp_actor(
    obs_dim: int,
    *,
    in_key: Keys = "observation",
    hidden: Sequence[int] = (256, 256),
    activation: type[nn.Module] = nn.ReLU,
    frame: str = "absolute",
) -> TensorDictSequential:
    """A deterministic MLP actor (DDPG): ``action = π · tanh(MLP(obs))`` (relative to upflow in the upflow frame).

    Args:
        obs_dim: Width of the input (the sum of the ``in_key`` entries' widths, see :func:`input_dim`).
        in_key: The entry read, or a list of entries, concatenated, e.g. ``["observation", "history"]`` (a tuple
            is one nested key).
        hidden: Hidden layer widths.
        activation: Hidden activation class.
        frame: ``"absolute"`` or ``"upflow"`` (see the module docstring; reads ``flow`` too).

    Returns:
        A module reading ``in_key`` and writing ``action_param`` (pre-activation) and ``action`` ``(*B, 1)``.
    """
    net = TensorDictModule(_mlp(obs_dim, 1, hidden, activation), in_keys=_keys(in_key), out_keys=["action_param"])
    return TensorDictSequential(net, *_heading_output(frame))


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
            upflow direction plus ``π · tanh(·)``; reads ``flow`` too). See the module docstring.

    Returns:
        A ``ProbabilisticActor`` writing ``loc``, ``scale``, ``action`` ``(*B, 1)`` and ``action_log_prob``. Under
        ``ExplorationType.DETERMINISTIC`` the action is the distribution's deterministic sample (mode / mean).
    """
    head = _gaussian_head(obs_dim, hidden, activation, scale_init, state_dependent_scale)
    module = TensorDictModule(head, in_keys=_keys(in_key), out_keys=["loc", "scale"])
    return _probabilistic(module, distribution=distribution, frame=frame)


# --------------------------------------------------------------------------------------------------------- LSTMs


def lstm_actor(
    obs_dim: int,
    *,
    in_key: NestedKey = "observation",
    hidden_size: int = 64,
    num_layers: int = 2,
    head: Sequence[int] = (64,),
    activation: type[nn.Module] = nn.ReLU,
    rec_key: str = "actor_rec",
    frame: str = "absolute",
) -> TensorDictSequential:
    """The paper's actor LSTM: an LSTM with ``num_layers`` (2) layers, then a nonlinear output layer to a heading.

    Args:
        obs_dim: Width of ``in_key``.
        in_key: The observation entry.
        hidden_size: LSTM hidden size.
        num_layers: Stacked LSTM layers.
        head: Hidden widths of the MLP between the LSTM and the ``π · tanh`` output.
        activation: Activation of the head.
        rec_key: Where the recurrent state lives: ``(rec_key, "h")``, ``(rec_key, "c")``, each
            ``(*B, num_layers, hidden_size)``.
        frame: ``"absolute"`` or ``"upflow"`` (see the module docstring; reads ``flow`` too).

    Returns:
        A module reading ``in_key``, ``is_init`` and the state, writing ``actor_embed``, ``action_param``, ``action``
        and ``("next", rec_key, "h" / "c")``.
    """
    embed = f"{rec_key.removesuffix('_rec')}_embed"
    return TensorDictSequential(
        _lstm(obs_dim, hidden_size, num_layers, in_key, embed, rec_key),
        TensorDictModule(_mlp(hidden_size, 1, head, activation), in_keys=[embed], out_keys=["action_param"]),
        *_heading_output(frame),
    )


def lstm_critic(
    obs_dim: int,
    *,
    in_key: NestedKey = "observation",
    action_key: NestedKey = ACTION_KEY,
    hidden_size: int = 64,
    num_layers: int = 3,
    head: Sequence[int] = (64,),
    activation: type[nn.Module] = nn.ReLU,
    rec_key: str = "critic_rec",
    frame: str = "absolute",
) -> TensorDictSequential:
    """The paper's critic LSTM: an LSTM with ``num_layers`` (3) layers over ``obs ⊕ action``, then a nonlinear layer.

    During collection only the actor runs, so the stored critic state stays at the primer's zeros: in the loss (in
    recurrent mode) the critic starts each sampled sequence from a zero state and unrolls along it.

    Args:
        obs_dim: Width of ``in_key`` (without the action).
        in_key: The observation entry.
        action_key: The action entry (width 1).
        hidden_size: LSTM hidden size.
        num_layers: Stacked LSTM layers.
        head: Hidden widths of the MLP after the LSTM.
        activation: Activation of the head.
        rec_key: Where the recurrent state lives; must differ from the actor's.
        frame: ``"absolute"`` or ``"upflow"`` (the action as ``(cos, sin)`` relative to upflow, see
            :func:`mlp_critic`).

    Returns:
        A module reading ``in_key``, ``action``, ``is_init`` and the state, writing ``critic_input``,
        ``critic_embed``, ``state_action_value`` ``(*B, 1)`` and ``("next", rec_key, "h" / "c")``.
    """
    prefix = rec_key.removesuffix("_rec")
    pre, action_in, width = _action_input(frame, action_key, prefix)
    cat = TensorDictModule(_Cat(), in_keys=[in_key, action_in], out_keys=[f"{prefix}_input"])
    return TensorDictSequential(
        *pre,
        cat,
        _lstm(obs_dim + width, hidden_size, num_layers, f"{prefix}_input", f"{prefix}_embed", rec_key),
        TensorDictModule(
            _mlp(hidden_size, 1, head, activation), in_keys=[f"{prefix}_embed"], out_keys=["state_action_value"]
        ),
    )


def lstm_value(
    obs_dim: int,
    *,
    in_key: NestedKey = "observation",
    hidden_size: int = 64,
    num_layers: int = 1,
    head: Sequence[int] = (64,),
    activation: type[nn.Module] = nn.Tanh,
    rec_key: str = "value_rec",
) -> TensorDictSequential:
    """A recurrent state-value function (recurrent PPO).

    Args:
        obs_dim: Width of ``in_key``.
        in_key: The observation entry.
        hidden_size: LSTM hidden size.
        num_layers: Stacked LSTM layers.
        head: Hidden widths of the MLP after the LSTM.
        activation: Activation of the head.
        rec_key: Where the recurrent state lives; must differ from the actor's.

    Returns:
        A module writing ``value_embed``, ``state_value`` ``(*B, 1)`` and ``("next", rec_key, "h" / "c")``.
    """
    embed = f"{rec_key.removesuffix('_rec')}_embed"
    return TensorDictSequential(
        _lstm(obs_dim, hidden_size, num_layers, in_key, embed, rec_key),
        TensorDictModule(_mlp(hidden_size, 1, head, activation), in_keys=[embed], out_keys=["state_value"]),
    )


def lstm_gaussian_actor(
    obs_dim: int,
    *,
    in_key: NestedKey = "observation",
    hidden_size: int = 64,
    num_layers: int = 1,
    head: Sequence[int] = (64,),
    activation: type[nn.Module] = nn.Tanh,
    distribution: str | None = None,
    scale_init: float = 1.0,
    state_dependent_scale: bool = False,
    rec_key: str = "actor_rec",
    frame: str = "absolute",
) -> ProbabilisticActor:
    """A stochastic recurrent actor (recurrent PPO).

    Args:
        obs_dim: Width of ``in_key``.
        in_key: The observation entry.
        hidden_size: LSTM hidden size.
        num_layers: Stacked LSTM layers.
        head: Hidden widths of the MLP after the LSTM.
        activation: Activation of the head.
        distribution: ``"tanh_normal"``, ``"normal"`` or ``None`` (see :func:`mlp_gaussian_actor`).
        scale_init: Initial standard deviation (rad).
        state_dependent_scale: Predict the scale from the LSTM output instead of learning one free parameter.
        rec_key: Where the recurrent state lives.
        frame: ``"absolute"`` or ``"upflow"`` (see :func:`mlp_gaussian_actor`).

    Returns:
        A ``ProbabilisticActor`` writing ``loc``, ``scale``, ``action``, ``action_log_prob`` and
        ``("next", rec_key, "h" / "c")``.
    """
    embed = f"{rec_key.removesuffix('_rec')}_embed"
    module = TensorDictSequential(
        _lstm(obs_dim, hidden_size, num_layers, in_key, embed, rec_key),
        TensorDictModule(
            _gaussian_head(hidden_size, head, activation, scale_init, state_dependent_scale),
            in_keys=[embed],
            out_keys=["loc", "scale"],
        ),
    )
    return _probabilistic(module, distribution=distribution, frame=frame)


# ------------------------------------------------------------------------------------------ critics of TD3Learner


class QCritic(nn.Module):
    """``num_q`` Q-functions on a shared view of the history: an optional LSTM trunk, then Q heads ``Q_j(z, a)``.

    The trunk (an ``LSTMModule``, or ``None`` for the MLP critic) reads the observation only, so it can run during
    collection and store its recurrent state with the data, like the actor's. The heads read the trunk's embedding
    ``z`` (or the observation entries themselves without a trunk) and the action's features. Q at another action is
    then a head evaluation on the same ``z``, without unrolling the trunk again
    (:class:`plume_rl.training.td3.TD3Learner`).

    Attributes:
        trunk: The recurrent trunk (writes :attr:`embed_keys`), or ``None``.
        heads: One module per Q-function; head ``j`` writes ``("q", str(j))``, shape ``(*B, 1)``.
        embed_keys: The entries the heads read besides the action.
    """

    def __init__(
        self, trunk: TensorDictModuleBase | None, heads: Sequence[TensorDictModuleBase], embed_keys: Sequence[NestedKey]
    ) -> None:
        super().__init__()
        self.trunk = trunk
        self.heads = nn.ModuleList(heads)
        self.embed_keys = list(embed_keys)

    def embed(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Runs the trunk (if any) on ``tensordict``, in place; returns it."""
        return tensordict if self.trunk is None else self.trunk(tensordict)

    def q(self, tensordict: TensorDictBase) -> list[torch.Tensor]:
        """Every head's Q ``(*B, 1)`` at the ``action`` in ``tensordict`` (the embedding must be there already)."""
        return [head(tensordict).get(("q", str(j))) for j, head in enumerate(self.heads)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Embedding, then every head; writes ``state_action_value`` (the first head's Q) too."""
        qs = self.q(self.embed(tensordict))
        tensordict.set("state_action_value", qs[0])
        return tensordict


class _LayerNormMLP(nn.Sequential):
    """Linear → LayerNorm → ReLU blocks, then a linear output (LayerNorm critics, Ball et al. 2023)."""

    def __init__(self, in_dim: int, out_dim: int, hidden: Sequence[int]) -> None:
        layers: list[nn.Module] = []
        for width in hidden:
            layers += [nn.Linear(in_dim, width), nn.LayerNorm(width), nn.ReLU()]
            in_dim = width
        super().__init__(*layers, nn.Linear(in_dim, out_dim))

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return super().forward(torch.cat(inputs, dim=-1))


def q_critic(
    obs_dim: int,
    *,
    in_key: Keys = "observation",
    recurrent: bool = False,
    hidden_size: int = 64,
    num_layers: int = 1,
    head: Sequence[int] = (64, 64),
    num_q: int = 2,
    layer_norm: bool = True,
    action_key: NestedKey = ACTION_KEY,
    rec_key: str = "critic_rec",
    frame: str = "absolute",
) -> QCritic:
    """The critic of :class:`plume_rl.training.td3.TD3Learner`: twin (``num_q``) Q heads, optionally on an LSTM trunk.

    Args:
        obs_dim: Width of the ``in_key`` entries.
        in_key: The observation entry (one, for a recurrent trunk) or entries.
        recurrent: An LSTM trunk over ``in_key`` (state under ``rec_key``; give the env its primer with
            :func:`make_primers`).
        hidden_size: LSTM hidden size.
        num_layers: LSTM layers.
        head: Hidden widths of each Q head.
        num_q: Q heads (2: TD3's clipped double Q).
        layer_norm: LayerNorm after every hidden layer of the heads.
        action_key: The action entry.
        rec_key: Where the trunk's recurrent state lives.
        frame: ``"absolute"`` or ``"upflow"``: how the heads read the action (see the module docstring).

    Returns:
        The :class:`QCritic`.
    """
    if num_q < 1:
        raise ValueError(f"num_q must be >= 1, got {num_q}")
    prefix = rec_key.removesuffix("_rec")
    if recurrent:
        if isinstance(in_key, list):
            raise ValueError("a recurrent critic reads one observation entry")
        trunk = _lstm(obs_dim, hidden_size, num_layers, in_key, f"{prefix}_embed", rec_key)
        embed_keys, embed_dim = [f"{prefix}_embed"], hidden_size
    else:
        trunk, embed_keys, embed_dim = None, _keys(in_key), obs_dim
    heads = []
    for j in range(num_q):
        pre, action_in, width = _action_input(frame, action_key, prefix)
        net = (
            _LayerNormMLP(embed_dim + width, 1, head)
            if layer_norm
            else _CatThen(_mlp(embed_dim + width, 1, head, nn.ReLU))
        )
        heads.append(
            TensorDictSequential(
                *pre, TensorDictModule(net, in_keys=[*embed_keys, action_in], out_keys=[("q", str(j))])
            )
        )
    return QCritic(trunk, heads, embed_keys)


class _Cat(nn.Module):
    """Concatenates its inputs along the last dimension."""

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return torch.cat(inputs, dim=-1)


class _CatThen(nn.Sequential):
    """``nn.Sequential`` over the concatenation of its inputs (so that a head can read several entries)."""

    def forward(self, *inputs: torch.Tensor):
        return super().forward(torch.cat(inputs, dim=-1) if len(inputs) > 1 else inputs[0])


def make_primers(*modules: nn.Module) -> list[TensorDictPrimer]:
    """The env primers the recurrent networks in ``modules`` need, one per ``LSTMModule`` found.

    Append each to the env (``env.append_transform(primer)``) after ``InitTracker``, so the recurrent states are in
    the env's specs, filled with zeros at reset and carried from step to step.

    Args:
        *modules: Any modules; the ``LSTMModule`` instances inside them are collected (each once).

    Returns:
        The primers, in the order the LSTMs are found.

    Raises:
        ValueError: If two LSTMs use the same state keys (an actor and a critic must not share a state).
    """
    primers: list[TensorDictPrimer] = []
    seen: set[int] = set()
    keys: set = set()
    for module in modules:
        for sub in module.modules():
            if isinstance(sub, LSTMModule) and id(sub) not in seen:
                seen.add(id(sub))
                state_keys = set(sub.in_keys[1:3])
                if state_keys & keys:
                    raise ValueError(f"two LSTMs share the recurrent state keys {sorted(map(str, state_keys & keys))}")
                keys |= state_keys
                primers.append(sub.make_tensordict_primer())
    return primers
