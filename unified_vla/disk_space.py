"""Telling a full disk (or quota) from other write errors, and saying how much is left.

Shared by the writers that clean up after themselves (checkpoint saves, collections) and the CLI's last-resort
one-line message. An ``OSError`` says so by its errno, safetensors only in its message ("I/O error: No space left on
device (os error 28)"), ``shutil.Error`` only in its text, and ``torch.save`` not at all ("unexpected pos 704 vs
662", measured on a full tmpfs): for those, what is left free tells.
"""

from __future__ import annotations

import errno
import shutil
from pathlib import Path

DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
DISK_FULL_WORDS = ("no space left on device", "os error 28", "[errno 28]", "disk quota exceeded", "os error 122",
                   "[errno 122]", "storagefull")
LOW_FREE_BYTES = 16 << 20  # a write error with less than this left free on the disk: the disk filled up


def _existing(path: str | Path) -> Path:
    path = Path(path)
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def free_bytes(path: str | Path) -> int | None:
    """Free bytes on the file system of ``path`` (its nearest existing folder), for this user; None if unknown."""
    try:
        return shutil.disk_usage(_existing(path)).free
    except OSError:
        return None


def disk_full(err: BaseException, folder: str | Path) -> bool:
    """Whether ``err``, raised by a write under ``folder``, is a full disk (or quota)."""
    if isinstance(err, OSError) and err.errno in DISK_FULL_ERRNOS:
        return True
    if any(words in str(err).lower() for words in DISK_FULL_WORDS):
        return True
    free = free_bytes(folder)
    return free is not None and free < LOW_FREE_BYTES


def free_text(path: str | Path) -> str:
    """E.g. "12.0 MiB free on /data" (the nearest existing folder of ``path``)."""
    free, where = free_bytes(path), _existing(path)
    if free is None:
        return f"free space unknown on {where}"
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if free >= size:
            return f"{free / size:.1f} {unit} free on {where}"
    return f"{free} bytes free on {where}"
