"""Expert labels on the learner's own states (DAgger, Ross, Gordon & Bagnell 2011).

The experts of this project (surge/cast, the DP expert) are online policies: each keeps a per-vehicle state built
from the vehicle's own measurements, whatever steered the vehicle. :class:`ExpertLabeller` runs one beside the
learner, in the collection policy, and writes what the expert would have done at every step to
:data:`EXPERT_ACTION_KEY`, leaving ``action`` to the learner. The supervised recipe uses the labels twice:

* DAgger rounds after behaviour cloning: the clone drives, the expert labels, and the actor is cloned again on the
  demonstrations plus the labelled rollouts (:func:`plume_rl.training.losses.masked_bc_loss` with
  ``target_key=EXPERT_ACTION_KEY``);
* the BC term of TD3+BC during RL reads the labels of the online data too, so the anchor to the expert covers the
  states the learner visits, not only the expert's.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["EXPERT_ACTION_KEY", "ExpertLabeller"]

#: The expert's heading (rad) at every step, beside the ``action`` that was taken.
EXPERT_ACTION_KEY = "expert_action"


class ExpertLabeller(TensorDictModuleBase):
    """Runs ``expert`` on every step and writes its heading to :data:`EXPERT_ACTION_KEY`; ``action`` is untouched.

    Put it first in the collection policy (``TensorDictSequential(labeller, actor, ...)``): the learner's actor then
    writes ``action`` after it.

    Args:
        expert: A policy module writing ``action`` (e.g. :class:`~plume_rl.policies.SurgeCastPolicy`), built for the
            env the labeller runs in.
    """

    def __init__(self, expert: TensorDictModuleBase) -> None:
        super().__init__()
        self.expert = expert
        self.in_keys = list(getattr(expert, "in_keys", []))
        self.out_keys = [EXPERT_ACTION_KEY]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the expert's heading ``(*B, 1)`` without changing any other entry."""
        view = tensordict.copy()  # shallow: the expert's "action" lands here, not in tensordict
        tensordict.set(EXPERT_ACTION_KEY, self.expert(view).get("action").detach())
        return tensordict
