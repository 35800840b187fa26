"""Atomic file writes, the one home of the pattern: the content goes to a temporary file beside
the target (named per process, so parallel writers never share one), is fsynced, and is renamed
over the target, so a crash leaves the old file or the new one, never part of either.

Leftovers of a crash end in ``.tmp`` (`TMP_SUFFIX`); readers that clean up look for that."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

TMP_SUFFIX = ".tmp"


def temporary_beside(path: str | Path) -> Path:
    """The temporary name this process writes `path` through (its folder created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f"{path.name}.{os.getpid()}{TMP_SUFFIX}")


def write_atomic(path: str | Path, write: Callable[[Path], object], fsync: bool = True) -> Path:
    """Call ``write(tmp)`` to fill a temporary file, then rename it onto `path`; on any error the
    temporary file is removed and `path` is left as it was."""
    path = Path(path)
    tmp = temporary_beside(path)
    try:
        write(tmp)
        if fsync:                      # through a read-only descriptor: not a second write of tmp
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write `text` to `path` atomically."""
    return write_atomic(path, lambda tmp: tmp.write_text(text))
