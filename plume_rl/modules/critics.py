"""The critic of :class:`plume_rl.training.td3.TD3Learner`: twin Q heads on an optional LSTM trunk.

:func:`q_critic` builds a :class:`QCritic`; its heads read the action in an action frame
(:mod:`plume_rl.modules.frames`), its trunk is an LSTM of :mod:`plume_rl.modules.lstm`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn

from plume_rl.modules.frames import ACTION_KEY, Keys, _action_input, _keys
from plume_rl.modules.lstm import _lstm, _lstm_input
from plume_rl.modules.mlp import _CatThen, _mlp
from plume_rl.modules.on_tensors import Entries, forward_entries

__all__ = ["QCritic", "q_critic"]


class QCritic(nn.Module):
    """``num_q`` Q-functions on a shared view of the history: an optional LSTM trunk, then Q heads ``Q_j(z, a)``.

    The trunk (an ``LSTMModule``, after a concatenation when it reads several entries, or ``None`` for the MLP
    critic) reads the observation entries only, so it can run during collection and store its recurrent state with
    the data, like the actor's. The heads read the trunk's embedding ``z`` (with ``shortcut``, the observation
    entries too; without a trunk, the entries themselves) and the action's features. Q at another action is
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

    def embed_entries(self, entries: Entries, batch_size: Sequence[int], *, recurrent: bool = False) -> Entries:
        """:meth:`embed` on a dict of tensors (:func:`~plume_rl.modules.on_tensors.forward_entries`), in place."""
        return entries if self.trunk is None else forward_entries(self.trunk, entries, batch_size, recurrent=recurrent)

    def q_entries(self, entries: Entries, batch_size: Sequence[int]) -> list[torch.Tensor]:
        """:meth:`q` on a dict of tensors (:func:`~plume_rl.modules.on_tensors.forward_entries`)."""
        return [forward_entries(head, entries, batch_size)[("q", str(j))] for j, head in enumerate(self.heads)]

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
    shortcut: bool = False,
) -> QCritic:
    """The critic of :class:`plume_rl.training.td3.TD3Learner`: twin (``num_q``) Q heads, optionally on an LSTM trunk.

    Args:
        obs_dim: Width of the ``in_key`` entries.
        in_key: The observation entry or entries (a recurrent trunk reads them concatenated at every step).
        recurrent: An LSTM trunk over ``in_key`` (state under ``rec_key``; give the env its primer with
            :func:`~plume_rl.modules.lstm.make_primers`).
        hidden_size: LSTM hidden size.
        num_layers: LSTM layers.
        head: Hidden widths of each Q head.
        num_q: Q heads (2: TD3's clipped double Q).
        layer_norm: LayerNorm after every hidden layer of the heads.
        action_key: The action entry.
        rec_key: Where the trunk's recurrent state lives.
        frame: ``"absolute"`` or ``"upflow"``: how the heads read the action (see :mod:`plume_rl.modules.frames`).
        shortcut: With a trunk, the heads read the current observation beside its embedding (``Q(z_t, o_t, a_t)``;
            see :func:`~plume_rl.modules.lstm_actor`).

    Returns:
        The :class:`QCritic`.
    """
    if num_q < 1:
        raise ValueError(f"num_q must be >= 1, got {num_q}")
    prefix = rec_key.removesuffix("_rec")
    if recurrent:
        pre, lstm_in = _lstm_input(in_key, prefix)
        lstm = _lstm(obs_dim, hidden_size, num_layers, lstm_in, f"{prefix}_embed", rec_key)
        trunk = TensorDictSequential(*pre, lstm) if pre else lstm
        embed_keys, embed_dim = [f"{prefix}_embed"], hidden_size
        if shortcut:
            embed_keys, embed_dim = [*embed_keys, *_keys(in_key)], hidden_size + obs_dim
    elif shortcut:
        raise ValueError("shortcut needs a recurrent trunk: an MLP critic reads the observation already")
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
