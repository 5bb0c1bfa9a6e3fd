"""A CPU stand-in for a GPU run: tensors that plume-rl creates without naming a device land on ``meta``.

On a GPU machine the env's device is ``cuda`` while torch's default device stays ``cpu``, so any tensor that plume-rl
creates without ``device=`` ends up on the wrong device and the next operation that mixes it with the env's tensors
fails. :class:`ForeignDefaultDevice` recreates that situation on a CPU-only machine: factory calls (``torch.zeros``,
``torch.tensor``, ``torch.rand`` ...) made *from plume-rl's own code* without a ``device`` argument produce ``meta``
tensors, which cannot be mixed with the ``cpu`` tensors of an env built with ``device="cpu"``. Only calls made
directly by plume-rl's code are redirected; torch's, torchrl's and tensordict's own (``nn.Linear``'s weights, a
transform's buffers) are left alone: they are moved with ``.to(device)``, as in a real GPU run. So are 0-d tensors,
which torch lets mix with CUDA tensors as scalars.
"""

from __future__ import annotations

import sys
from typing import Any

import torch
from torch.overrides import TorchFunctionMode

FACTORIES = {
    torch.zeros,
    torch.ones,
    torch.empty,
    torch.full,
    torch.tensor,
    torch.as_tensor,
    torch.arange,
    torch.linspace,
    torch.logspace,
    torch.eye,
    torch.rand,
    torch.randn,
    torch.randint,
    torch.randperm,
}


def _caller() -> tuple[str, str]:
    """The module and ``file:line`` of the code that called the torch function (not torch's own wrappers)."""
    frame = sys._getframe(2)  # 0: here, 1: __torch_function__, 2: the caller
    name = frame.f_globals.get("__name__", "")
    return name, f"{frame.f_code.co_filename}:{frame.f_lineno}"


class ForeignDefaultDevice(TorchFunctionMode):
    """Within this mode, plume-rl's device-less tensor factories create ``meta`` tensors.

    Attributes:
        caught: ``(function name, caller)`` of every redirected call, for the failure message.
    """

    def __init__(self) -> None:
        super().__init__()
        self.caught: list[str] = []

    def __torch_function__(self, func: Any, types: Any, args: tuple = (), kwargs: dict | None = None) -> Any:
        kwargs = dict(kwargs or {})
        out = func(*args, **kwargs)
        if func in FACTORIES and kwargs.get("device") is None and isinstance(out, torch.Tensor) and out.dim() > 0:
            # a 0-d CPU tensor is left as it is: torch lets it mix with CUDA tensors as a scalar
            name, where = _caller()
            copies = func in (torch.tensor, torch.as_tensor) and args and isinstance(args[0], torch.Tensor)
            if (name == "plume_rl" or name.startswith("plume_rl.")) and not copies:
                self.caught.append(f"torch.{func.__name__} at {where}")
                out = func(*args, **{**kwargs, "device": "meta"})
        return out
