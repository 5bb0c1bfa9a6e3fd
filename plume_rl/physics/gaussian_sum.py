"""Concentration of a filament plume: a sum of isotropic 2-D Gaussians, dense or with far blocks culled.

A filament ``i`` at ``X_i`` with variance ``σ_i² = σ_0² + γ · age`` carries an amount ``Q`` of chemical, so the
concentration at a point ``x`` is

.. math::
    c(\\mathbf x) = \\sum_i \\frac{Q}{2\\pi\\sigma_i^2}
    \\exp\\left(-\\frac{|\\mathbf x - \\mathbf X_i|^2}{2\\sigma_i^2}\\right).

:func:`gaussian_concentration` evaluates every (point, filament) pair; :func:`culled_concentration` skips the blocks of
consecutive ring slots that are out of reach of a point; :func:`filament_concentration` is the dense sum over a ring
(the kernel :class:`~plume_rl.physics.filaments.FilamentPlume` compiles).
"""

from __future__ import annotations

import math

import torch

__all__ = ["EXP_FLOOR", "culled_concentration", "filament_concentration", "gaussian_concentration"]

#: Exponents are clamped at this floor before ``exp``: ``exp(-80) ≈ 2e-35``, so a filament's contribution changes by
#: less than ``2e-35 · Q / (2πσ²)``, while ``exp`` of arguments that underflow takes a slow path on this CPU build
#: (~15x slower; most filament-vehicle pairs are far apart).
EXP_FLOOR = -80.0


def gaussian_concentration(
    points: torch.Tensor,
    pos: torch.Tensor,
    var: torch.Tensor,
    weight: torch.Tensor,
) -> torch.Tensor:
    """Sum of isotropic 2-D Gaussians at query points.

    Args:
        points: Query positions (m), shape ``(B, P, 2)``.
        pos: Filament centres (m), shape ``(B, N, 2)``.
        var: Filament variances (m²), shape ``(B, N)``.
        weight: Filament amounts (0 for switched-off slots), shape ``(B, N)``.

    Returns:
        Concentration, shape ``(B, P)``.
    """
    inv = 0.5 / var
    amp = weight * inv / math.pi  # Q / (2 pi var)
    if torch.compiler.is_compiling() or points.requires_grad or pos.requires_grad or var.requires_grad:
        d2 = (points.unsqueeze(2) - pos.unsqueeze(1)).square().sum(-1)  # (B, P, N)
        e = (-d2 * inv.unsqueeze(1)).clamp(min=EXP_FLOOR)
        return (amp.unsqueeze(1) * torch.exp(e)).sum(-1)
    # Eager: few passes over the (B, P, N) pairs, in place, and the weighted sum as one batched mat-vec product.
    dx = points[..., 0:1] - pos[..., 0].unsqueeze(1)
    dy = points[..., 1:2] - pos[..., 1].unsqueeze(1)
    e = dx.mul_(dx).addcmul_(dy, dy).mul_(inv.neg().unsqueeze(1))
    e = e.clamp_(min=EXP_FLOOR).exp_()
    return torch.bmm(e, amp.to(e.dtype).unsqueeze(-1)).squeeze(-1)


def culled_concentration(
    points: torch.Tensor,
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    *,
    initial_size: float,
    growth_rate: float,
    amount: float,
    block: int = 50,
) -> torch.Tensor:
    """The concentration of a ring of filaments (as :func:`filament_concentration`), skipping far blocks of them.

    The slots are cut into blocks of ``block`` consecutive slots (consecutive releases, so a compact stretch of the
    plume). A block is skipped for a query point when even its nearest possible filament (at the point's distance to
    the bounding box of all the block's slots, with the block's largest variance) has an exponent below
    :data:`EXP_FLOOR`, i.e. every filament of the block contributes less than ``e^-80 ≈ 2e-35`` of its amplitude.
    The remaining (point, block) pairs, typically ~10% in a plume-tracing batch, are evaluated exactly as in
    :func:`gaussian_concentration`. Slots past the last whole block are evaluated densely.

    Args:
        points: Query positions (m), shape ``(B, P, 2)``.
        pos: Filament centres (m), shape ``(B, N, 2)``.
        age: Filament ages (s), shape ``(B, N)``.
        active: Whether each slot holds a filament, shape ``(B, N)``.
        initial_size: Standard deviation ``σ_0`` of a new filament's profile (m).
        growth_rate: Growth ``γ`` of the variance with age (m²/s).
        amount: Chemical carried by one filament ``Q`` (concentration units · m²).
        block: Slots per block.

    Returns:
        Concentration, shape ``(B, P)``.
    """
    b, p, _ = points.shape
    n = pos.shape[1]
    nb = n // block
    m = nb * block
    s0sq, gamma = initial_size**2, growth_rate
    dt = points.dtype
    if nb == 0:
        return gaussian_concentration(points, pos, s0sq + gamma * age, active.to(dt) * amount)
    # Planar blocks (B, nb, 2, block): one copy, then contiguous rows for the reductions and the gathers below.
    xy = pos[:, :m].reshape(b, nb, block, 2).transpose(2, 3).contiguous()
    # Bounding box of each block's slots (switched-off ones included: that only makes the test looser), and the
    # reach beyond which even the block's widest filament (ages grow along the block) is below e^EXP_FLOOR:
    # exp(-d² / (2 var)) >= e^EXP_FLOOR needs d² <= -2 EXP_FLOOR var.
    lo, hi = xy.amin(-1), xy.amax(-1)  # (B, nb, 2)
    reach2 = age[:, :m].reshape(b, nb, block).amax(-1).mul_(-2.0 * EXP_FLOOR * gamma).add_(-2.0 * EXP_FLOOR * s0sq)
    ctr = (lo + hi).mul_(0.5)
    half = (hi - lo).mul_(0.5)
    gx = (points[..., 0:1] - ctr[:, None, :, 0]).abs_().sub_(half[:, None, :, 0]).clamp_min_(0.0)  # (B, P, nb)
    gy = (points[..., 1:2] - ctr[:, None, :, 1]).abs_().sub_(half[:, None, :, 1]).clamp_min_(0.0)
    near = gx.mul_(gx).addcmul_(gy, gy) <= reach2.unsqueeze(1)  # squared distance from the point to the box
    hb, hp, hk = near.nonzero().unbind(1)  # T (plume, point, block) pairs to evaluate
    rows = hb * nb + hk
    pt = hb * p + hp
    fxy = xy.view(b * nb, 2, block).index_select(0, rows)  # (T, 2, block)
    inv = age[:, :m].reshape(b * nb, block).index_select(0, rows).mul_(gamma).add_(s0sq).reciprocal_()  # 1 / var
    on = active[:, :m].reshape(b * nb, block).index_select(0, rows)
    inv = inv.masked_fill_(~on, 0.0)  # switched-off slots contribute nothing
    qq = points.reshape(b * p, 2).index_select(0, pt)  # (T, 2)
    dx = qq[:, 0:1] - fxy[:, 0]
    dy = qq[:, 1:2] - fxy[:, 1]
    e = dx.mul_(dx).addcmul_(dy, dy).mul_(inv).mul_(-0.5).clamp_(min=EXP_FLOOR).exp_()
    part = e.mul_(inv).sum(-1)  # (T,): sum of exp(-d² / (2 var)) / var
    out = torch.zeros(b * p, dtype=dt, device=pos.device).index_add_(0, pt, part, alpha=amount / (2.0 * math.pi))
    out = out.view(b, p)
    if m < n:  # the slots after the last whole block
        out = out + gaussian_concentration(points, pos[:, m:], s0sq + gamma * age[:, m:], active[:, m:].to(dt) * amount)
    return out


def filament_concentration(
    points: torch.Tensor,
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    s0sq: float,
    gamma: float,
    q: float,
) -> torch.Tensor:
    """The dense plume concentration as one pure function (compiled into one fused reduction).

    Args:
        points: Query positions (m), shape ``(B, P, 2)``.
        pos: Filament centres (m), shape ``(B, N, 2)``.
        age: Filament ages (s), shape ``(B, N)``.
        active: Whether each slot holds a filament, shape ``(B, N)``.
        s0sq: Variance ``σ_0²`` of a new filament (m²).
        gamma: Growth ``γ`` of the variance with age (m²/s).
        q: Amount ``Q`` per filament.

    Returns:
        Concentration, shape ``(B, P)``.
    """
    weight = active.to(points.dtype) * q
    return gaussian_concentration(points, pos, s0sq + gamma * age, weight)
