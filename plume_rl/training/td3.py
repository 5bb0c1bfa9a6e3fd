"""TD3 (Fujimoto et al. 2018) with an optional behaviour-cloning term (TD3+BC), on transitions or sequence slices.

One learner serves the MLP DDPG recipe (batches of transitions ``[N]``) and the LSTM recipe (batches of slices
``[B, T]`` from :func:`plume_rl.training.replay.make_replay_buffer` with ``slice_len``; padded steps are masked out
by ``("collector", "mask")``). With ``num_q=1``, ``policy_noise=0`` and ``actor_every=1`` it is DDPG.

**Why not ``torchrl.objectives.TD3Loss``.** For a recurrent critic TorchRL's DDPG/TD3 losses unroll the critic once
per Q they need (data action, actor action, target action) and start it from a zero state. Here the critic is a
:class:`~plume_rl.modules.QCritic`: an LSTM trunk over the observation, whose state is stored with the data like
the actor's (R2D2's stored state, Kapturowski et al. 2019), and Q heads on the trunk's embedding and the action. One
update then unrolls each of the four networks once over ``T`` steps:

* actor over ``o_0..o_{T-1}`` from the stored state at the slice start (with grad);
* target actor over ``o_1..o_T`` (the ``next`` entries) from the stored ``next`` state of the first step;
* critic trunk over ``o_0..o_{T-1}`` (with grad), target trunk over ``o_1..o_T``;

and evaluates the heads at the data action (value loss), the actor's action (actor loss, on the detached
embedding) and the smoothed target action (the clipped double-Q target).

Every network runs on the batch's tensors (:func:`plume_rl.modules.on_tensors.forward_entries`), not through
tensordict: the same numbers, in ~12–15 % less time per update of the LSTM recipes (docs/training.md).

The TD target is ``y = r + γ (1 − terminated) min_j Q'_j(z'_{t+1}, π'(o_{t+1}) + ε)``, with ``ε`` Gaussian noise of
``policy_noise`` rad clipped to ``±noise_clip`` (target-policy smoothing). The actor loss is ``−Q_1 / mean|Q_1|``,
plus ``bc_weight · BC`` (TD3+BC, Fujimoto & Gu 2021), the BC term being the
circular distance ``1 − cos(π(o) − a)`` to the expert's heading: on every real row that carries an expert label
(:data:`~plume_rl.training.dagger.EXPERT_ACTION_KEY`, DAgger), else on the batch's expert rows (negative trajectory
ids) against their stored action.
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from plume_rl.modules import ACTION_KEY, QCritic, wrap_heading
from plume_rl.modules.on_tensors import Entries, entries_of, forward_entries
from plume_rl.training.dagger import EXPERT_ACTION_KEY
from plume_rl.training.losses import circular_distance, masked_mean
from plume_rl.training.replay import DISCOUNT_KEY, MASK_KEY, TRAJ_KEY

__all__ = ["TD3Learner"]


class TD3Learner(nn.Module):
    """Actor, critic, their targets and optimisers, and one TD3(+BC) update.

    Args:
        actor: Deterministic actor writing ``action`` (rad), e.g. :func:`plume_rl.modules.lstm_actor`.
        critic: :func:`plume_rl.modules.q_critic`.
        gamma: Discount.
        tau: Soft target-update rate.
        lr_actor: Adam learning rate of the actor.
        lr_critic: Adam learning rate of the critic.
        max_grad_norm: Gradient-norm clip of both networks.
        policy_noise: Standard deviation (rad) of the target-policy smoothing noise (0: none).
        noise_clip: Clip of that noise (rad).
        actor_every: Critic updates per actor update (TD3's delayed policy updates).
        recurrent: Batches are ``[B, T]`` slices (LSTM networks) rather than ``[N]`` transitions.
        fused_adam: Both optimisers as torch's fused Adam kernel (faster; the default multi-tensor Adam's numbers
            only to rounding).
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        critic: QCritic,
        *,
        gamma: float,
        tau: float,
        lr_actor: float,
        lr_critic: float,
        max_grad_norm: float = 10.0,
        policy_noise: float = 0.2,
        noise_clip: float = 0.5,
        actor_every: int = 2,
        recurrent: bool = False,
        fused_adam: bool = False,
    ) -> None:
        super().__init__()
        if not 0 < gamma <= 1 or not 0 < tau <= 1:
            raise ValueError(f"need 0 < gamma <= 1 and 0 < tau <= 1, got gamma={gamma}, tau={tau}")
        if policy_noise < 0 or noise_clip < 0 or actor_every < 1:
            raise ValueError("policy_noise and noise_clip must be >= 0 and actor_every >= 1")
        self.actor, self.critic = actor, critic
        self.target_actor = copy.deepcopy(actor).requires_grad_(False)
        self.target_critic = copy.deepcopy(critic).requires_grad_(False)
        self.gamma, self.tau, self.max_grad_norm = float(gamma), float(tau), float(max_grad_norm)
        self.policy_noise, self.noise_clip, self.actor_every = float(policy_noise), float(noise_clip), int(actor_every)
        self.recurrent = bool(recurrent)
        # the parameter lists, walked once (the optimisers hold these same tensors; every update reuses them)
        self._actor_params, self._critic_params = list(actor.parameters()), list(critic.parameters())
        self._target_params = [*self.target_actor.parameters(), *self.target_critic.parameters()]
        # foreach: one multi-tensor kernel per Adam step instead of a loop over the parameters; the same numbers to
        # the bit as torch's default on the CPU (tested), ~0.5 ms less per update of the LSTM recipes
        kind = {"fused": True} if fused_adam else {"foreach": True}
        self.opt_actor = torch.optim.Adam(self._actor_params, lr=lr_actor, **kind)
        self.opt_critic = torch.optim.Adam(self._critic_params, lr=lr_critic, **kind)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))

    # ----------------------------------------------------------------------------------------------- state
    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """The optimisers by name (for checkpoints and learning-rate changes)."""
        return {"opt_actor": self.opt_actor, "opt_critic": self.opt_critic}

    @torch.no_grad()
    def sync_targets(self) -> None:
        """Copies the networks into their targets (after pretraining)."""
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.target_critic.load_state_dict(self.critic.state_dict())

    @torch.no_grad()
    def soft_update(self) -> None:
        """``θ' ← (1 − τ) θ' + τ θ`` for both target networks (one fused ``lerp`` over every parameter)."""
        torch._foreach_lerp_(self._target_params, [*self._actor_params, *self._critic_params], self.tau)

    # ----------------------------------------------------------------------------------------------- pieces
    def _run(self, module: TensorDictModuleBase, entries: Entries, shape: torch.Size) -> Entries:
        return forward_entries(module, entries, shape, recurrent=self.recurrent)

    def _next(self, batch: TensorDictBase) -> Entries:
        """The ``next`` observations as a sequence of their own: no resets inside, states from the first step."""
        nxt = entries_of(batch.get("next"))
        if self.recurrent:
            nxt["is_init"] = torch.zeros_like(batch.get("is_init"))
        return nxt

    @torch.no_grad()
    def td_target(self, batch: TensorDictBase) -> torch.Tensor:
        """``r + γ (1 − terminated) min_j Q'_j(z', π'(o') + ε)``, shape like the reward.

        On n-step transitions (:func:`~plume_rl.training.replay.n_step_transitions`) ``r`` is the window's discounted
        return and ``γ`` is the batch's own :data:`~plume_rl.training.replay.DISCOUNT_KEY` (``γ^m``).
        """
        nxt, shape = self._next(batch), batch.shape
        self._run(self.target_actor, nxt, shape)
        self.target_critic.embed_entries(nxt, shape, recurrent=self.recurrent)
        if self.policy_noise > 0:
            a = nxt[ACTION_KEY]
            eps = (torch.randn_like(a) * self.policy_noise).clamp(-self.noise_clip, self.noise_clip)
            nxt[ACTION_KEY] = wrap_heading(a + eps)
        q_next = torch.stack(self.target_critic.q_entries(nxt, shape)).min(0).values
        reward = batch.get(("next", "reward"))
        terminated = batch.get(("next", "terminated")).to(reward.dtype)
        discount = batch.get(DISCOUNT_KEY, None)  # n-step transitions carry their own γ^m
        return reward + (self.gamma if discount is None else discount) * (1.0 - terminated) * q_next

    def critic_loss(self, batch: TensorDictBase, mask: torch.Tensor) -> tuple[torch.Tensor, Entries]:
        """The TD loss of every head at the data action; also returns the entries with the critic's embedding."""
        y = self.td_target(batch)
        cur = entries_of(batch)
        self.critic.embed_entries(cur, batch.shape, recurrent=self.recurrent)
        qs = self.critic.q_entries(cur, batch.shape)
        losses = [masked_mean(nn.functional.smooth_l1_loss(q, y, reduction="none"), mask) for q in qs]
        return torch.stack(losses).sum(), cur

    def actor_loss(self, cur: Entries, mask: torch.Tensor, bc_weight: float) -> tuple[torch.Tensor, dict[str, float]]:
        """``−Q_1(z, π(o)) / mean|Q_1| (+ bc_weight · BC)``, with the critic's embedding detached.

        The Q term is always divided by its mean magnitude (TD3+BC's ``λ``), so the actor's gradient keeps its scale
        when the BC weight anneals to 0 (a switch to the raw ``−Q`` would multiply it by ``mean|Q|`` at once, and
        Adam's second-moment estimate would take ~1/(1 − β₂) steps to catch up).
        """
        td = dict(cur)
        for key in self.critic.embed_keys:
            td[key] = td[key].detach()
        data_action, shape = td[ACTION_KEY], mask.shape[:-1]
        self._run(self.actor, td, shape)
        q = self._run(self.critic.heads[0], td, shape)[("q", "0")]
        q_mean = masked_mean(q, mask)
        info = {"q": float(q_mean.detach())}
        q_term = -q_mean / masked_mean(q.detach().abs(), mask).clamp_min(1e-3)
        if bc_weight <= 0:
            return q_term, info
        labels = td.get(EXPERT_ACTION_KEY)
        if labels is None:  # only the demonstrations' rows, against their own actions
            rows = (td[TRAJ_KEY] < 0).unsqueeze(-1).to(mask.dtype) * mask
            bc = masked_mean(circular_distance(td[ACTION_KEY], data_action), rows)
        else:
            bc = masked_mean(circular_distance(td[ACTION_KEY], labels), mask)
        info["loss_bc"] = float(bc.detach())
        return q_term + bc_weight * bc, info

    # ----------------------------------------------------------------------------------------------- update
    def update(self, batch: TensorDictBase, *, update_actor: bool = True, bc_weight: float = 0.0) -> dict[str, float]:
        """One critic step, and an actor step every ``actor_every`` updates (if ``update_actor``); soft updates.

        Args:
            batch: ``[B, T]`` slices (recurrent) or ``[N]`` transitions, with ``MASK_KEY`` where padded.
            update_actor: Whether the actor may learn (False while only the critic warms up).
            bc_weight: Weight of the BC term on expert rows (TD3+BC); 0 for plain TD3.

        Returns:
            ``loss_value``, and ``loss_actor``, ``q`` (and ``loss_bc``) on actor steps.
        """
        mask = batch.get(MASK_KEY, None)
        reward = batch.get(("next", "reward"))
        mask = torch.ones_like(reward) if mask is None else mask.reshape(reward.shape).to(reward.dtype)
        loss_value, cur = self.critic_loss(batch, mask)
        self.opt_critic.zero_grad(set_to_none=True)
        loss_value.backward()
        nn.utils.clip_grad_norm_(self._critic_params, self.max_grad_norm)
        self.opt_critic.step()
        result = {"loss_value": float(loss_value.detach())}
        self.updates += 1
        if update_actor and int(self.updates) % self.actor_every == 0:
            loss_actor, info = self.actor_loss(cur, mask, bc_weight)
            self.opt_actor.zero_grad(set_to_none=True)
            loss_actor.backward(inputs=self._actor_params)  # not the critic's weight gradients: none needed here
            nn.utils.clip_grad_norm_(self._actor_params, self.max_grad_norm)
            self.opt_actor.step()
            result.update(loss_actor=float(loss_actor.detach()), **info)
        self.soft_update()
        return result
