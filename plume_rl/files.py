"""Small helpers for the files and folders plume-rl writes."""

from __future__ import annotations

import re

__all__ = ["safe_name"]


def safe_name(text: str, default: str = "run") -> str:
    """``text`` as a file or folder name (``default`` if nothing is left).

    Runs of characters other than letters, digits, ``.``, ``_`` and ``-`` become ``_``; leading and trailing dots and
    underscores are stripped.
    """
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or default
