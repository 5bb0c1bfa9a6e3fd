"""Small helpers for the files and folders plume-rl writes."""

from __future__ import annotations

import os
import re

__all__ = ["default_file_mode", "safe_name"]


def default_file_mode() -> int:
    """The permissions a plain ``open(path, "w")`` would give a new file: ``0o666`` less the umask.

    Files written atomically start as private temporary files (``0o600``); they get this mode before they are
    renamed into place, so that figures, reports and checkpoints are as readable as any other file the user makes.
    """
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def safe_name(text: str, default: str = "run") -> str:
    """``text`` as a file or folder name (``default`` if nothing is left).

    Runs of characters other than letters, digits, ``.``, ``_`` and ``-`` become ``_``; leading and trailing dots and
    underscores are stripped.
    """
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or default
