"""Action frames: how the actors' output becomes a heading, and how the critics read the action.

Actors write ``action``, the heading (rad) in ``[-π, π]`` (a ``π · tanh`` output layer, or a ``TanhNormal`` scaled to
``[-π, π]``). ``frame="absolute"`` (the paper's) makes the output layer's ``π · tanh`` the heading itself.
``frame="upflow"`` makes it the heading *relative to the upflow direction* measured at the vehicle,
``action = wrap(atan2(-u_y, -u_x) + π · tanh(·))`` (read from the raw ``flow`` entry), so that a zero pre-activation
steers upflow and casting is ±π/2; the critic then reads the action as ``(cos, sin)`` of that relative heading, which
is continuous across ±π. The stochastic actors (PPO) take the frame too: their Gaussian's mean is
``atan2(-u_y, -u_x) + π · tanh(·)``, with a ``normal`` distribution
(:func:`~plume_rl.modules.mlp.mlp_gaussian_actor`). The action written is always the absolute heading the env
expects, so the policy file, the evaluation and the expert data are the same in both frames.

The deterministic actors' output layer is ``heading_output="tanh"`` (the paper's ``π · tanh`` of one pre-activation)
or ``"vector"``: ``atan2(y, x)`` of a two-entry ``action_param``, a heading on the whole circle without an end. In the
upflow frame the ``π · tanh`` output ends at ``±π``, straight downflow, which is where a cast's turn from one side to
the other passes: a clone taught to make that turn by the circular loss is pushed along the shortest way, into the
end, and its ``tanh`` saturates there (``docs/training.md``, the twenty-sixth session). The vector output starts
upflow (its bias ``(1, 0)``) and turns either way.

The entries the factories share (:data:`ACTION_KEY`, :data:`FLOW_KEY`, an input's :data:`Keys`) and
:func:`input_dim` live here too.
"""

from __future__ import annotations

import math

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhModule, TanhNormal

from plume_rl.physics.geometry import upflow_heading, wrap_angle

__all__ = ["ACTION_KEY", "FLOW_KEY", "FRAMES", "HEADING_HIGH", "HEADING_LOW", "HEADING_OUTPUTS", "input_dim"]

#: The action entry every actor writes: the heading (rad).
ACTION_KEY = "action"
#: The raw flow reading (m/s) the upflow frame is measured from.
FLOW_KEY = "flow"
#: Action frames of the deterministic actors and critics.
FRAMES = ("absolute", "upflow")
#: Bounds of the heading written by the actors (rad).
HEADING_LOW, HEADING_HIGH = -math.pi, math.pi
#: Output layers of the deterministic actors: ``π · tanh`` of one pre-activation, or ``atan2`` of a 2-vector.
HEADING_OUTPUTS = ("tanh", "vector")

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


def _heading_tanh(in_key: NestedKey, out_key: NestedKey = ACTION_KEY) -> TanhModule:
    """Maps an unbounded pre-activation to a heading in ``[-π, π]`` (``π · tanh``)."""
    return TanhModule(in_keys=[in_key], out_keys=[out_key], low=HEADING_LOW, high=HEADING_HIGH)


def _check_frame(frame: str) -> None:
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")


def _check_heading_output(heading_output: str) -> int:
    """The width of ``action_param`` for ``heading_output`` (1 or 2); an unknown one is a ``ValueError``."""
    if heading_output not in HEADING_OUTPUTS:
        raise ValueError(f"heading_output must be one of {HEADING_OUTPUTS}, got {heading_output!r}")
    return 1 if heading_output == "tanh" else 2


class _VectorHeading(nn.Module):
    """``atan2(y, x)`` of the last dimension's entries ``(x, y)``: a heading (rad) in ``[-π, π]``, shape ``(*B, 1)``.

    The gradient grows as ``1 / |(x, y)|``; at the origin it is undefined, so ``x`` is kept off ``0`` there by
    ``1e-6``.
    """

    def forward(self, param: torch.Tensor) -> torch.Tensor:
        x, y = param[..., :1], param[..., 1:2]
        x = torch.where((x == 0) & (y == 0), torch.full_like(x, 1e-6), x)
        return torch.atan2(y, x)


def init_heading_output(net: nn.Module, heading_output: str) -> None:
    """Sets the last linear layer's bias of a ``"vector"`` output to ``(1, 0)``: the untrained actor heads at 0 rad.

    ``0`` is upflow in the upflow frame, as the ``π · tanh`` output's zero pre-activation is. A ``"tanh"`` output is
    left as built.
    """
    if _check_heading_output(heading_output) == 2:
        last = [m for m in net.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            last.bias.copy_(torch.tensor([1.0, 0.0], dtype=last.bias.dtype, device=last.bias.device))


def _upflow(flow: torch.Tensor) -> torch.Tensor:
    """The upflow direction ``atan2(-u_y, -u_x)`` (rad), shape ``(*B, 1)``, of flow readings ``(*B, 2)`` (m/s)."""
    return upflow_heading(flow, keepdim=True)


class _UpflowHeading(nn.Module):
    """``wrap(atan2(-u_y, -u_x) + relative)``: a heading relative to the upflow direction, made absolute (rad)."""

    def forward(self, flow: torch.Tensor, relative: torch.Tensor) -> torch.Tensor:
        return wrap_angle(_upflow(flow) + relative)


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


def _heading_output(frame: str, heading_output: str = "tanh") -> list[TensorDictModuleBase]:
    """The modules from ``action_param`` to ``action`` in ``frame``, through ``heading_output``."""
    _check_frame(frame)
    out_key = ACTION_KEY if frame == "absolute" else "action_relative"
    if _check_heading_output(heading_output) == 1:
        first = _heading_tanh("action_param", out_key)
    else:
        first = TensorDictModule(_VectorHeading(), in_keys=["action_param"], out_keys=[out_key])
    if frame == "absolute":
        return [first]
    return [first, TensorDictModule(_UpflowHeading(), in_keys=[FLOW_KEY, "action_relative"], out_keys=[ACTION_KEY])]


def _action_input(frame: str, action_key: NestedKey, prefix: str) -> tuple[list[TensorDictModuleBase], NestedKey, int]:
    """The modules that turn ``action_key`` into the critic's action input, that input's key and its width."""
    _check_frame(frame)
    if frame == "absolute":
        return [], action_key, 1
    key = f"{prefix}_action_features"
    return [TensorDictModule(_RelativeActionFeatures(), in_keys=[FLOW_KEY, action_key], out_keys=[key])], key, 2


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
