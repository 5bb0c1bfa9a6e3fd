"""Loss factories shared by the recipes: DDPG (MLP and recurrent), PPO (MLP and recurrent), behaviour cloning.

All losses come from ``torchrl.objectives``; this module only sets them up the same way for every recipe.
Headings are angles, so behaviour cloning compares them on the circle (``1 - cos Δ``), not by squared difference.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import set_recurrent_mode
from torchrl.objectives import BCLoss, ClipPPOLoss, DDPGLoss, SoftUpdate, ValueEstimators
from torchrl.objectives.value import GAE

__all__ = ["circular_bc_loss", "circular_distance", "ddpg_loss", "masked_bc_loss", "masked_mean", "ppo_loss"]


def circular_distance(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``1 - cos(pred - target)`` per element: 0 for equal headings, 2 for opposite ones, smooth across ±π."""
    return 1.0 - torch.cos(pred - target)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The mean of ``x`` over the entries where ``mask`` (broadcast like ``x``, 0/1) is set; 0 if none is."""
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def ddpg_loss(
    actor: TensorDictModuleBase, critic: TensorDictModuleBase, *, gamma: float, tau: float
) -> tuple[DDPGLoss, SoftUpdate]:
    """``DDPGLoss`` with target actor and critic, a TD(0) value estimator, and its ``SoftUpdate``.

    Args:
        actor: Deterministic actor writing ``action``.
        critic: Critic writing ``state_action_value``.
        gamma: Discount.
        tau: Soft-update rate of the target networks (``θ' ← (1 - τ) θ' + τ θ``).

    Returns:
        ``(loss, target_updater)``; call ``target_updater.step()`` after each optimiser step.
    """
    loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True, loss_function="smooth_l1")
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss, SoftUpdate(loss, tau=tau)


def circular_bc_loss(actor: TensorDictModuleBase) -> BCLoss:
    """``BCLoss`` of a deterministic heading actor against the ``action`` stored in the data (e.g. the DP expert's)."""
    return BCLoss(actor, loss_function=circular_distance)


def masked_bc_loss(
    actor: TensorDictModuleBase,
    batch: TensorDictBase,
    *,
    recurrent: bool,
    target_key: str = "action",
    mask_key: tuple[str, str] = ("collector", "mask"),
) -> torch.Tensor:
    """The mean circular distance between the actor's heading and a stored one, over the real steps.

    Args:
        actor: A heading actor; a stochastic one is cloned by its deterministic heading.
        batch: ``[N]`` transitions, or ``[B, T]`` sequences (each from its stored state at ``t = 0``, e.g. whole
            episodes from :func:`plume_rl.training.replay.pad_episodes`); ``mask_key`` marks real steps if present.
        recurrent: Run the actor in recurrent mode over ``[B, T]``.
        target_key: The heading to clone: ``action`` (demonstrations) or the expert's labels
            (:data:`plume_rl.training.dagger.EXPERT_ACTION_KEY`).
        mask_key: The entry marking real steps.

    Returns:
        The scalar loss.
    """
    target = batch.get(target_key)
    td = batch.copy()
    with set_recurrent_mode(recurrent), set_exploration_type(ExplorationType.DETERMINISTIC):
        actor(td)
    dist = circular_distance(td.get("action"), target)
    mask = batch.get(mask_key, None)
    if mask is None:
        return dist.mean()
    return masked_mean(dist, mask.reshape(dist.shape).to(dist.dtype))


def ppo_loss(
    actor: TensorDictModuleBase,
    value: TensorDictModule,
    *,
    gamma: float,
    lmbda: float,
    clip_epsilon: float,
    entropy_coef: float,
) -> tuple[ClipPPOLoss, GAE]:
    """``ClipPPOLoss`` and the ``GAE`` advantage module that feeds it.

    Args:
        actor: Probabilistic actor writing ``action`` and ``action_log_prob``.
        value: Value network writing ``state_value``.
        gamma: Discount.
        lmbda: GAE ``λ``.
        clip_epsilon: PPO clip ``ε``.
        entropy_coef: Entropy bonus coefficient.

    Returns:
        ``(loss, advantage)``; run ``advantage(batch)`` (no grad) before the PPO epochs over ``batch``.
    """
    advantage = GAE(gamma=gamma, lmbda=lmbda, value_network=value, average_gae=True)
    loss = ClipPPOLoss(
        actor, value, clip_epsilon=clip_epsilon, entropy_coeff=entropy_coef, loss_critic_type="smooth_l1"
    )
    return loss, advantage
