"""LSTM factories: the paper's recurrent actor and critic (recurrent DDPG), a recurrent value and Gaussian actor (PPO).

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

The outputs and action frames are those of the MLP factories (:mod:`plume_rl.modules.mlp`,
:mod:`plume_rl.modules.frames`).

Typical use::

    env = standard_transforms(make_env("paper", 16))
    actor = lstm_actor(9)
    critic = lstm_critic(9)
    for primer in make_primers(actor, critic):
        env.append_transform(primer)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential, dispatch
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs import TensorDictPrimer
from torchrl.modules import LSTMModule, ProbabilisticActor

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
from plume_rl.modules.mlp import _Cat, _CatThen, _gaussian_head, _mlp

__all__ = ["lstm_actor", "lstm_critic", "lstm_gaussian_actor", "lstm_value", "make_primers"]


class _SelectedLSTM(LSTMModule):
    """An ``LSTMModule`` that touches only the entries it reads and writes, and unrolls sequences without packing.

    ``LSTMModule.forward`` reshapes the whole tensordict it is given (to ``[B, 1]`` at every collection step, and
    back), and a collector's tensordict holds every entry of the env and the policy. One step (outside recurrent
    mode) is computed here on the tensors themselves, as ``LSTMModule`` computes it: the state zeroed where
    ``is_init``, one ``nn.LSTM`` step, the next state written under ``next``.

    Sequences (recurrent mode) are unrolled as ``LSTMModule`` unrolls them, each piece between resets from the state
    stored at its first step (:meth:`unroll`). Where a sequence restarts after ``t = 0`` (PPO's rollouts),
    ``LSTMModule`` packs the pieces (``pack_padded_sequence``), which on the CPU runs a per-step kernel 3-5x slower
    than the fused one on a padded batch (issue 10: ``[16, 64]`` pieces, one 64-wide layer, forward and backward 29.8
    against 7.5 ms); here the pieces are padded and unrolled together, and each step's output read back from its
    piece: the same outputs, to float rounding (the kernels sum in another order). In recurrent mode only the output
    is written: ``LSTMModule``'s next states there are placeholders (zeros but at each piece's end), and the data's
    own stored next states are left as they are. :meth:`step` and :meth:`unroll` work on tensors
    (:mod:`plume_rl.modules.on_tensors` runs a learner's networks with them).
    """

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.recurrent_mode:
            return self._one_step(tensordict)
        (x_key, h_key, c_key, init_key), y_key = self.in_keys, self.out_keys[0]
        x = tensordict.get(x_key)
        if x.ndim < 2:
            raise ValueError(f"recurrent mode needs [..., T] sequences, got {x_key!r} of shape {tuple(x.shape)}")
        h, c = tensordict.get(h_key, None), tensordict.get(c_key, None)
        lead, steps = x.shape[:-2], x.shape[-2]

        def rows(t: torch.Tensor | None, trailing: int) -> torch.Tensor | None:
            return None if t is None else t.reshape(-1, steps, *t.shape[t.ndim - trailing :])

        y = self.unroll(rows(x, 1), rows(h, 2), rows(c, 2), rows(tensordict.get(init_key), 1))
        tensordict.set(y_key, y.reshape(*lead, steps, y.shape[-1]))
        return tensordict

    def _one_step(self, tensordict: TensorDictBase) -> TensorDictBase:
        (x_key, h_key, c_key, init_key), out_keys = self.in_keys, self.out_keys
        x, h, c = tensordict.get(x_key), tensordict.get(h_key, None), tensordict.get(c_key, None)
        init = None if h is None or c is None else tensordict.get(init_key)
        for key, value in zip(out_keys, self.step(x, h, c, init), strict=True):
            tensordict.set(key, value)
        return tensordict

    def step(
        self, x: torch.Tensor, h: torch.Tensor | None, c: torch.Tensor | None, is_init: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step on tensors, as ``LSTMModule`` takes it outside recurrent mode.

        Args:
            x: Inputs ``(*B, in)``.
            h: States ``(*B, layers, hidden)`` (``None``: zeros).
            c: As ``h``.
            is_init: ``(*B, 1)``: where set, the state is zeroed first (a new episode); unused without a state.

        Returns:
            The output ``(*B, hidden)`` and the next ``h`` and ``c``.
        """
        batch, layers, width = x.shape[:-1], self.lstm.num_layers, self.lstm.hidden_size
        n = batch.numel()
        if h is None or c is None:
            h = c = x.new_zeros(n, layers, width)
        else:  # a new episode starts from zeros
            fresh = is_init.reshape(n, 1, 1)
            h = torch.where(fresh, torch.zeros((), dtype=h.dtype), h.reshape(n, layers, width))
            c = torch.where(fresh, torch.zeros((), dtype=c.dtype), c.reshape(n, layers, width))
        y, (h, c) = self.lstm(
            x.reshape(n, 1, x.shape[-1]), (h.transpose(0, 1).contiguous(), c.transpose(0, 1).contiguous())
        )
        return (
            y.reshape(*batch, width),
            h.transpose(0, 1).reshape(*batch, layers, width),
            c.transpose(0, 1).reshape(*batch, layers, width),
        )

    def unroll(
        self,
        x: torch.Tensor,
        h: torch.Tensor | None,
        c: torch.Tensor | None,
        is_init: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Sequences on tensors, as ``LSTMModule`` in recurrent mode unrolls them.

        Args:
            x: Inputs ``(B, T, in)``.
            h: Stored states ``(B, T, layers, hidden)``; each piece starts from the state stored at its first step,
                not zeroed (``None``: zeros).
            c: As ``h``.
            is_init: ``(B, T, 1)``; a set entry after ``t = 0`` starts a new piece there (``None``: no resets).

        Returns:
            The outputs ``(B, T, hidden)``.
        """
        if is_init is not None and bool(is_init[:, 1:].any()):
            return self._unroll_pieces(x, h, c, is_init)
        if h is None or c is None:
            shape = (self.lstm.num_layers, x.shape[0], self.lstm.hidden_size)
            h = c = x.new_zeros(shape)
        else:
            h, c = h[:, 0].transpose(0, 1).contiguous(), c[:, 0].transpose(0, 1).contiguous()
        return self.lstm(x, (h, c))[0]

    def _unroll_pieces(
        self, x: torch.Tensor, h: torch.Tensor | None, c: torch.Tensor | None, is_init: torch.Tensor
    ) -> torch.Tensor:
        """:meth:`unroll` with resets inside: the pieces between them padded into one batch and unrolled together."""
        batch, steps = x.shape[:2]
        starts = is_init.reshape(batch, steps).clone()
        starts[:, 0] = True  # every row starts a piece
        starts = starts.reshape(-1)
        piece = starts.cumsum(0) - 1  # the piece of every step, in row-major order
        first = starts.nonzero().squeeze(-1)  # the flat index of every piece's first step
        pos = torch.arange(batch * steps, device=x.device) - first[piece]
        flat = x.reshape(batch * steps, x.shape[-1])
        padded = flat.new_zeros(first.numel(), int(pos.max()) + 1, flat.shape[-1]).index_put((piece, pos), flat)
        if h is None or c is None:
            h0 = c0 = x.new_zeros(self.lstm.num_layers, first.numel(), self.lstm.hidden_size)
        else:
            h0, c0 = (s.reshape(batch * steps, *s.shape[2:])[first].transpose(0, 1).contiguous() for s in (h, c))
        y = self.lstm(padded, (h0, c0))[0]
        return y[piece, pos].reshape(batch, steps, y.shape[-1])


def _lstm(
    input_size: int, hidden_size: int, num_layers: int, in_key: NestedKey, out_key: NestedKey, rec_key: str
) -> LSTMModule:
    """An LSTMModule with its state under ``rec_key`` (``(rec_key, "h")``, ``(rec_key, "c")``)."""
    h, c = (rec_key, "h"), (rec_key, "c")
    return _SelectedLSTM(
        input_size=input_size,
        hidden_size=hidden_size,
        num_layers=num_layers,
        in_keys=[in_key, h, c],
        out_keys=[out_key, ("next", *h), ("next", *c)],
    )


def _lstm_input(in_key: Keys, prefix: str) -> tuple[list[TensorDictModule], NestedKey]:
    """The entry an LSTM reads: ``in_key`` itself, or the concatenation of several entries as ``{prefix}_input``."""
    keys = _keys(in_key)
    if len(keys) == 1:
        return [], keys[0]
    return [TensorDictModule(_Cat(), in_keys=keys, out_keys=[f"{prefix}_input"])], f"{prefix}_input"


def _head_input(embed: NestedKey, in_key: Keys, hidden_size: int, obs_dim: int, shortcut: bool) -> tuple[list, int]:
    """The entries a head after an LSTM reads and their width: the LSTM's output, with ``shortcut`` also ``in_key``."""
    if shortcut:
        return [embed, *_keys(in_key)], hidden_size + obs_dim
    return [embed], hidden_size


def lstm_actor(
    obs_dim: int,
    *,
    in_key: Keys = "observation",
    hidden_size: int = 64,
    num_layers: int = 2,
    head: Sequence[int] = (64,),
    activation: type[nn.Module] = nn.ReLU,
    rec_key: str = "actor_rec",
    frame: str = "absolute",
    shortcut: bool = False,
    heading_output: str = "tanh",
) -> TensorDictSequential:
    """The paper's actor LSTM: an LSTM with ``num_layers`` (2) layers, then a nonlinear output layer to a heading.

    Args:
        obs_dim: Width of ``in_key`` (of its entries together).
        in_key: The observation entry, or entries concatenated at every step (e.g. ``["observation", "history"]``).
        hidden_size: LSTM hidden size.
        num_layers: Stacked LSTM layers.
        head: Hidden widths of the MLP between the LSTM and the ``π · tanh`` output.
        activation: Activation of the head.
        rec_key: Where the recurrent state lives: ``(rec_key, "h")``, ``(rec_key, "c")``, each
            ``(*B, num_layers, hidden_size)``.
        frame: ``"absolute"`` or ``"upflow"`` (see :mod:`plume_rl.modules.frames`; reads ``flow`` too).
        shortcut: The head reads the current observation beside the LSTM's output (``[h_t, o_t]``), so that what the
            present step shows needs no trip through the recurrence (the current-observation shortcut of Ni et al.
            2022's recurrent TD3).
        heading_output: ``"tanh"`` (``π · tanh`` of one output) or ``"vector"`` (``atan2`` of two: the whole circle,
            see :mod:`plume_rl.modules.frames`).

    Returns:
        A module reading ``in_key``, ``is_init`` and the state, writing ``actor_embed``, ``action_param``, ``action``
        and ``("next", rec_key, "h" / "c")``.
    """
    prefix = rec_key.removesuffix("_rec")
    embed = f"{prefix}_embed"
    pre, lstm_in = _lstm_input(in_key, prefix)
    head_in, width = _head_input(embed, in_key, hidden_size, obs_dim, shortcut)
    # without the shortcut: the paper's (and earlier policy files') layout
    net = _mlp(width, _check_heading_output(heading_output), head, activation)
    init_heading_output(net, heading_output)
    return TensorDictSequential(
        *pre,
        _lstm(obs_dim, hidden_size, num_layers, lstm_in, embed, rec_key),
        TensorDictModule(_CatThen(net) if shortcut else net, in_keys=head_in, out_keys=["action_param"]),
        *_heading_output(frame, heading_output),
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
            :func:`~plume_rl.modules.mlp.mlp_critic`).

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
    in_key: Keys = "observation",
    hidden_size: int = 64,
    num_layers: int = 1,
    head: Sequence[int] = (64,),
    activation: type[nn.Module] = nn.Tanh,
    rec_key: str = "value_rec",
    shortcut: bool = False,
) -> TensorDictSequential:
    """A recurrent state-value function (recurrent PPO).

    Args:
        obs_dim: Width of ``in_key`` (of its entries together).
        in_key: The observation entry, or entries concatenated at every step (e.g. ``["observation", "history"]``).
        hidden_size: LSTM hidden size.
        num_layers: Stacked LSTM layers.
        head: Hidden widths of the MLP after the LSTM.
        activation: Activation of the head.
        rec_key: Where the recurrent state lives; must differ from the actor's.
        shortcut: The head reads ``in_key`` beside the LSTM's output (as :func:`lstm_actor`'s).

    Returns:
        A module writing ``value_embed``, ``state_value`` ``(*B, 1)`` and ``("next", rec_key, "h" / "c")``.
    """
    prefix = rec_key.removesuffix("_rec")
    embed = f"{prefix}_embed"
    pre, lstm_in = _lstm_input(in_key, prefix)
    head_in, width = _head_input(embed, in_key, hidden_size, obs_dim, shortcut)
    net = _mlp(width, 1, head, activation)
    return TensorDictSequential(
        *pre,
        _lstm(obs_dim, hidden_size, num_layers, lstm_in, embed, rec_key),
        TensorDictModule(_CatThen(net) if shortcut else net, in_keys=head_in, out_keys=["state_value"]),
    )


def lstm_gaussian_actor(
    obs_dim: int,
    *,
    in_key: Keys = "observation",
    hidden_size: int = 64,
    num_layers: int = 1,
    head: Sequence[int] = (64,),
    activation: type[nn.Module] = nn.Tanh,
    distribution: str | None = None,
    scale_init: float = 1.0,
    state_dependent_scale: bool = False,
    rec_key: str = "actor_rec",
    frame: str = "absolute",
    shortcut: bool = False,
) -> ProbabilisticActor:
    """A stochastic recurrent actor (recurrent PPO).

    Args:
        obs_dim: Width of ``in_key`` (of its entries together).
        in_key: The observation entry, or entries concatenated at every step (e.g. ``["observation", "history"]``).
        hidden_size: LSTM hidden size.
        num_layers: Stacked LSTM layers.
        head: Hidden widths of the MLP after the LSTM.
        activation: Activation of the head.
        distribution: ``"tanh_normal"``, ``"normal"`` or ``None`` (see
            :func:`~plume_rl.modules.mlp.mlp_gaussian_actor`).
        scale_init: Initial standard deviation (rad).
        state_dependent_scale: Predict the scale from the LSTM output instead of learning one free parameter.
        rec_key: Where the recurrent state lives.
        frame: ``"absolute"`` or ``"upflow"`` (see :func:`~plume_rl.modules.mlp.mlp_gaussian_actor`).
        shortcut: The head reads ``in_key`` beside the LSTM's output (as :func:`lstm_actor`'s).

    Returns:
        A ``ProbabilisticActor`` writing ``loc``, ``scale``, ``action``, ``action_log_prob`` and
        ``("next", rec_key, "h" / "c")``.
    """
    prefix = rec_key.removesuffix("_rec")
    embed = f"{prefix}_embed"
    pre, lstm_in = _lstm_input(in_key, prefix)
    head_in, width = _head_input(embed, in_key, hidden_size, obs_dim, shortcut)
    module = TensorDictSequential(
        *pre,
        _lstm(obs_dim, hidden_size, num_layers, lstm_in, embed, rec_key),
        TensorDictModule(
            _gaussian_head(width, head, activation, scale_init, state_dependent_scale),
            in_keys=head_in,
            out_keys=["loc", "scale"],
        ),
    )
    return _probabilistic(module, distribution=distribution, frame=frame)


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
