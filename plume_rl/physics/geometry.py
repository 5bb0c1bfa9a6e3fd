"""Plane geometry shared by the env and the policies: angle wrapping, the upflow heading and the source draw.

Headings are in radians, anticlockwise from +x, as everywhere in the package. These are the one definition of each
idea: the env, the policies and the learners call them rather than writing their own.
"""

from __future__ import annotations

import math

import torch

__all__ = ["draw_sources", "upflow_heading", "wrap_angle"]


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Wraps angles into ``[-π, π)``: ``remainder(angle + π, 2π) - π``.

    Both ``π`` and ``-π`` map to ``-π`` (``atan2(sin, cos)``, the other common form, keeps ``π`` and differs in the
    last bits elsewhere). The result is off by at most the rounding of ``angle + π`` (about ``2e-7`` rad in float32),
    also for angles already in range.

    Args:
        angle: Angles (rad), any shape and floating dtype.

    Returns:
        The wrapped angles (rad), same shape and dtype.
    """
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def upflow_heading(flow: torch.Tensor, *, keepdim: bool = False) -> torch.Tensor:
    """The heading pointing against a flow vector, ``atan2(-u_y, -u_x)``, in ``[-π, π]``.

    A flow along +x gives ``-π`` (``atan2(-0.0, -u_x)``); a zero flow gives ``π`` or ``-π`` by the signs of its
    zeros.

    Args:
        flow: Flow vectors (m/s), shape ``(..., 2)``.
        keepdim: Keep the last dimension (size 1), e.g. to write an ``action`` of shape ``(B, 1)``.

    Returns:
        The upflow heading (rad), shape ``(...)``, or ``(..., 1)`` with ``keepdim``.
    """
    heading = torch.atan2(-flow[..., 1:2], -flow[..., 0:1])
    return heading if keepdim else heading.squeeze(-1)


def draw_sources(
    n: int,
    x: tuple[float, float],
    y: tuple[float, float],
    *,
    generator: torch.Generator,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """``n`` source positions drawn uniformly in the box ``x × y`` (a scenario's ``source`` section).

    One ``torch.rand(n, 2)`` draw from ``generator``, so a seeded generator gives the same sources every time. A
    range with equal ends fixes that coordinate.

    Args:
        n: Number of sources.
        x: ``(low, high)`` of the source x (m).
        y: ``(low, high)`` of the source y (m).
        generator: Source of randomness.
        device: Device of the result (that of ``generator``).

    Returns:
        Source positions (m), shape ``(n, 2)``.
    """
    u = torch.rand(n, 2, generator=generator, device=device)
    lo = torch.tensor([x[0], y[0]], device=device)
    hi = torch.tensor([x[1], y[1]], device=device)
    return lo + (hi - lo) * u
