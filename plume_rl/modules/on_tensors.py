"""The networks' forward on a dict of tensors: the numbers of their tensordict forward, without its bookkeeping.

A learner update runs each network a few times over one batch. Through TensorDict every call of every sub-module
pays for key lookups, shape checks, wrappers and, in an ``LSTMModule``, reshapes of the whole tensordict and a
zero-padded state at every step: on this project's small networks that bookkeeping was ~12–15 % of a TD3 update
(docs/training.md, "The learner's cost"). :func:`forward_entries` walks the same module tree over a plain ``dict``
of entries and calls the same ``nn.Module``\\ s on the same tensors in the same order, so the outputs, their
gradients and the random draws are those of the tensordict forward (tested to the bit in
``tests/test_on_tensors.py``):

* a ``TensorDictSequential`` (the exact class) runs its modules in order;
* a ``TensorDictModule`` (the exact class) calls its ``nn.Module`` on its ``in_keys`` and writes its ``out_keys``;
* the LSTMs of :mod:`plume_rl.modules.lstm` take one step (zeroing the state where ``is_init``) or, with
  ``recurrent``, unroll ``[B, T]`` sequences piece by piece between resets, each from the state stored at its first
  step, as their tensordict forward does; on sequences they write their output only, as there;
* anything else runs its own tensordict forward on a tensordict of the entries it reads.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.modules import set_recurrent_mode

from plume_rl.modules.lstm import _SelectedLSTM

__all__ = ["Entries", "entries_of", "forward_entries"]

#: Entries by key (a string, or a tuple for a nested key), as ``TensorDictBase.items(True, True)`` names them.
Entries = dict[NestedKey, torch.Tensor]


def entries_of(tensordict: TensorDictBase) -> Entries:
    """Every leaf entry of ``tensordict``, by its (nested) key; the tensors themselves, not copies."""
    return dict(tensordict.items(include_nested=True, leaves_only=True))


def forward_entries(
    module: TensorDictModuleBase, entries: Entries, batch_size: Sequence[int], *, recurrent: bool = False
) -> Entries:
    """Runs ``module`` on ``entries`` in place, as its tensordict forward would; returns ``entries``.

    Args:
        module: A network of :mod:`plume_rl.modules` (or any tensordict module).
        entries: The entries it reads; its outputs are written into the same dict.
        batch_size: The batch shape of the entries (``[N]``, or ``[B, T]`` sequences with ``recurrent``).
        recurrent: Sequences: the LSTMs unroll over the last batch dimension (``set_recurrent_mode(True)``).

    Returns:
        ``entries``, with the module's outputs.
    """
    if type(module) is TensorDictSequential:
        for sub in module.module:
            forward_entries(sub, entries, batch_size, recurrent=recurrent)
    elif type(module) is TensorDictModule:
        out = module.module(*(entries[k] for k in module.in_keys))
        outs = (out,) if isinstance(out, torch.Tensor) else out
        entries.update(zip(module.out_keys, outs, strict=True))  # a count that differs from out_keys raises
    elif isinstance(module, _SelectedLSTM):
        _lstm_entries(module, entries, recurrent)
    else:
        present = [k for k in module.in_keys if k in entries]
        td = TensorDict({k: entries[k] for k in present}, batch_size=batch_size)
        with set_recurrent_mode(recurrent):
            module(td)
        entries.update({k: td.get(k) for k in module.out_keys if k in td.keys(True, True)})
    return entries


def _lstm_entries(lstm: _SelectedLSTM, entries: Entries, recurrent: bool) -> None:
    (x_key, h_key, c_key, init_key), y_key = lstm.in_keys, lstm.out_keys[0]
    x, h, c = entries[x_key], entries.get(h_key), entries.get(c_key)
    if recurrent:
        entries[y_key] = lstm.unroll(x, h, c, entries[init_key])
    else:
        entries[y_key], entries[lstm.out_keys[1]], entries[lstm.out_keys[2]] = lstm.step(x, h, c, entries.get(init_key))
