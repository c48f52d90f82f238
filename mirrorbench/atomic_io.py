"""Atomic file writes: the whole file or nothing. Each write goes to a collision-free temporary
next to the target (``NAME.tmp-<uuid4 hex>``: not the pid, which repeats across machines) and is
moved into place with ``os.replace``; a failure removes the temporary and re-raises."""

from __future__ import annotations

import os
import uuid
from pathlib import Path

TMP_MARK = ".tmp-"


def temporary_name(path, suffix: str = "") -> Path:
    """A collision-free temporary next to ``path``, ending in ``suffix`` (for writers that pick
    the format by the extension)."""
    path = Path(path)
    return path.with_name(f"{path.name}{TMP_MARK}{uuid.uuid4().hex}{suffix}")


def atomic_write(path, write, suffix: str = "") -> Path:
    """``write(tmp_path)`` writes the file (``tmp_path`` ends in ``suffix``); it then replaces
    ``path`` in one step. Returns ``path``."""
    path = Path(path)
    tmp = temporary_name(path, suffix)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return atomic_write(path, lambda p: Path(p).write_bytes(data))


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode())
