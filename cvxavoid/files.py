"""Atomic file output: every file the toolkit writes goes through :func:`atomic_write`.

A temporary file in the target's directory is written and then renamed over the target with
``os.replace``, so a reader (or a crash) never sees a half-written file, and a failed write
leaves the previous file untouched.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["atomic_write"]


def _default_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write(
    path: str | os.PathLike[str], write: Callable[[IO], object], *, binary: bool = False
) -> Path:
    """Write ``path`` atomically with ``write(fh)`` and return it.

    Parameters
    ----------
    path : path-like
        Target file; its directory must exist.
    write : callable
        Called with the open temporary file (text, UTF-8, ``newline=""``; or binary).
    binary : bool
        Open the temporary file in binary mode (figures).

    Raises
    ------
    OSError
        If the temporary file cannot be created or written; the target is unchanged and the
        temporary file is removed.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name}.",
                               suffix=".tmp")
    try:
        if binary:
            fh = os.fdopen(fd, "wb")
        else:
            fh = os.fdopen(fd, "w", encoding="utf-8", newline="")
        with fh:
            write(fh)
        os.chmod(tmp, _default_mode())  # mkstemp makes 0600; give the usual umask mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path
