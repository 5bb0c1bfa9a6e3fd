"""Loss factories shared by the recipes: DDPG (MLP and recurrent), PPO (MLP and recurrent), behaviour cloning.

All losses come from ``torchrl.objectives``; this module only sets them up the same way for every recipe.
Headings are angles, so behaviour cloning compares them on the circle (``1 - cos Δ``), not by squared difference.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.objectives import BCLoss, ClipPPOLoss, DDPGLoss, SoftUpdate, ValueEstimators
from torchrl.objectives.value import GAE

__all__ = ["circular_bc_loss", "circular_distance", "ddpg_loss", "ppo_loss"]


def circular_distance(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``1 - cos(pred - target)`` per element: 0 for equal headings, 2 for opposite ones, smooth across ±π."""
    return 1.0 - torch.cos(pred - target)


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
