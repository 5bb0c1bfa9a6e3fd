"""Behaviour cloning of a heading actor on demonstrations, shared by every recipe (Section VI-D's pretraining).

Recurrent actors clone whole episodes from their first step (zero state), so every step sees the history it had
when the expert acted; MLP actors clone transitions. An optional second batch (the clone's own rollouts, labelled by
the expert: DAgger) is cloned against its :data:`~plume_rl.training.dagger.EXPERT_ACTION_KEY` in the same step.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from plume_rl.training.dagger import EXPERT_ACTION_KEY
from plume_rl.training.losses import masked_bc_loss
from plume_rl.training.replay import TRAJ_KEY, pad_episodes

__all__ = ["BehaviourCloning"]


class BehaviourCloning:
    """Adam steps of the circular BC loss of ``actor`` on ``demos``.

    Args:
        actor: A heading actor (deterministic, or stochastic: its deterministic heading is cloned).
        demos: The demonstrations, flat ``[N]`` and episode-contiguous (:func:`plume_rl.training.blocks.expert_data`).
        recurrent: Clone whole padded episodes in recurrent mode.
        batch_size: Episodes (recurrent) or transitions per step.
        lr: Adam learning rate.
    """

    def __init__(
        self, actor: TensorDictModuleBase, demos: TensorDictBase, *, recurrent: bool, batch_size: int, lr: float
    ) -> None:
        self.actor, self.recurrent, self.batch_size = actor, bool(recurrent), int(batch_size)
        # only what the actor reads and the loss needs: each step's gather then copies a fraction of the data
        present = set(demos.keys(True, True))
        demos = demos.select(*(k for k in dict.fromkeys([*actor.in_keys, "action", TRAJ_KEY]) if k in present))
        self.demos = pad_episodes(demos) if recurrent else demos
        self.optimizer = torch.optim.Adam(actor.parameters(), lr=lr, foreach=True)  # the default's numbers, faster

    def step(self, labelled: TensorDictBase | None = None) -> float:
        """One step on a batch of demonstrations (plus ``labelled`` data, cloned against the expert's labels)."""
        demo = self.demos[torch.randint(self.demos.shape[0], (self.batch_size,), device=self.demos.device)]
        loss = masked_bc_loss(self.actor, demo, recurrent=self.recurrent)
        if labelled is not None:
            loss = loss + masked_bc_loss(self.actor, labelled, recurrent=self.recurrent, target_key=EXPERT_ACTION_KEY)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return float(loss.detach())
