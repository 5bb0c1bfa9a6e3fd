"""Progress bars on stderr, shown on a terminal only: the one place that decides when and how a bar appears."""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["progress_bar", "stderr_is_terminal"]


def stderr_is_terminal() -> bool:
    """Whether stderr is an interactive terminal (bars there; none in logs, pipes and CI)."""
    return hasattr(sys.stderr, "isatty") and sys.stderr.isatty()


def progress_bar(total: int | None, *, unit: str, desc: str | None = None, show: bool | None = None, **kw: Any) -> Any:
    """A tqdm bar on stderr, disabled unless ``show`` (default: :func:`stderr_is_terminal`).

    Args:
        total: The count at the end (``None``: unknown).
        unit: What is counted (``"episode"``, ``"frame"``, ``"step"``).
        desc: A label in front of the bar.
        show: ``True``/``False`` to force; ``None`` shows it on a terminal only.
        **kw: Other ``tqdm`` arguments (``initial``, ``unit_scale``...).

    Returns:
        The ``tqdm`` bar (a no-op when disabled); close it, or use it as a context manager.
    """
    from tqdm.auto import tqdm

    disable = not (stderr_is_terminal() if show is None else show)
    return tqdm(total=total, unit=unit, desc=desc, dynamic_ncols=True, disable=disable, file=sys.stderr, **kw)
