"""The one way plume-rl writes files and folders: atomically, never overwriting what it was not told to.

Every writer of the package goes through :func:`atomic_write` (a file) or :func:`atomic_directory` (a folder):
the content goes to a temporary sibling (``.<name>.<random>.tmp`` for files, ``.<name>.tmp-<random>`` for
folders), is flushed to disk and then renamed into place, so a crash leaves the old version or the new one, never a
partial one. A temporary left by a crash starts with a dot, next to its destination, and is never read. The one file
written in place is a run folder's ``run.lock`` (:func:`plume_rl.runs.hold_run_dir`): a lock must stay the same file.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = [
    "atomic_directory",
    "atomic_write",
    "atomic_write_text",
    "default_file_mode",
    "safe_name",
    "set_aside_copies",
]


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


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _refuse(path: Path) -> FileExistsError:
    return FileExistsError(f"{path} exists; refusing to overwrite it")


def atomic_write(
    path: str | os.PathLike, write: Callable[[IO[Any]], Any], *, mode: str = "wb", overwrite: bool = True
) -> Path:
    """Writes ``path`` atomically: ``write(f)`` into a temporary sibling, fsync, then a rename into place.

    Args:
        path: The destination file; its folder is created.
        write: Called once with the open temporary file.
        mode: ``"wb"`` (binary) or ``"w"`` (UTF-8 text, no newline translation).
        overwrite: If false, an existing ``path`` is never replaced, even one that appears while writing (a hard
            link claims the name; on a file system without hard links the check and the rename are separate).

    Returns:
        ``path``.

    Raises:
        FileExistsError: If ``overwrite`` is false and ``path`` exists.
    """
    path = Path(path)
    if not overwrite and os.path.lexists(path):
        raise _refuse(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"newline": "", "encoding": "utf-8"})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, default_file_mode())
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # atomic and never overwrites, even if another writer got there first
            except FileExistsError:
                raise _refuse(path) from None
            except OSError:  # a file system without hard links
                if os.path.lexists(path):
                    raise _refuse(path) from None
                os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str, *, overwrite: bool = True) -> Path:
    """Writes ``text`` (UTF-8) to ``path`` atomically; see :func:`atomic_write`."""
    return atomic_write(path, lambda f: f.write(text), mode="w", overwrite=overwrite)


def set_aside_copies(path: str | os.PathLike) -> list[Path]:
    """The earlier versions of ``path`` that an :func:`atomic_directory` ``(replace=True)`` set aside, oldest first.

    A replacement moves the old folder to ``.<name>.old-<random>`` before renaming the new one into place, and removes
    it afterwards; a crash between the two renames leaves the old folder there and nothing at ``path``.
    """
    path = Path(path)
    return sorted(path.parent.glob(f".{path.name}.old-*")) if path.parent.is_dir() else []


@contextmanager
def atomic_directory(path: str | os.PathLike, *, allow_empty: bool = False, replace: bool = False) -> Iterator[Path]:
    """A folder that appears complete or not at all: fill the yielded temporary sibling; it is renamed on success.

    The temporary folder (``.<name>.tmp-<random>``, with the umask's permissions) is removed if the block raises.

    Args:
        path: The destination folder; its parent is created.
        allow_empty: Accept an existing empty folder at ``path`` (it is replaced).
        replace: Replace a folder at ``path``: it is set aside (:func:`set_aside_copies`), the new one is renamed into
            place and the old one is then removed; if that fails, the old one is put back. The caller decides
            whether the folder there may be replaced.

    Yields:
        The temporary folder to write into.

    Raises:
        FileExistsError: If ``path`` exists (and is not an empty folder when ``allow_empty``), unless ``replace``;
            checked before the block runs and again at the rename.
    """
    path = Path(path)

    def taken() -> bool:
        if replace or not os.path.lexists(path):
            return False
        return not (allow_empty and path.is_dir() and not path.is_symlink() and not any(path.iterdir()))

    def refuse() -> FileExistsError:
        what = "exists and is not an empty folder" if allow_empty else "exists"
        return FileExistsError(f"{path} {what}; refusing to overwrite it")

    if taken():
        raise refuse()
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        tag = secrets.token_hex(4)
        tmp = path.parent / f".{path.name}.tmp-{tag}"
        try:
            tmp.mkdir()
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"could not create a temporary folder next to {path}")
    old = path.parent / f".{path.name}.old-{tag}"
    try:
        yield tmp
        _fsync_dir(tmp)
        if taken():
            raise refuse()
        if replace and os.path.lexists(path):
            os.replace(path, old)
        try:
            os.replace(tmp, path)  # atomic; fails if path is (or became) a non-empty folder
        except OSError as e:
            raise refuse() from e
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if os.path.lexists(old) and not os.path.lexists(path):
            os.replace(old, path)
        raise
    _fsync_dir(path.parent)
    shutil.rmtree(old, ignore_errors=True)
