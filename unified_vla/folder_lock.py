"""An OS-level, one-writer lock on a folder, for writers that replace the folder as a whole.

``uvla collect`` writes a copy beside its dataset and renames it into place at the end, so a lock file
*inside* the folder would be swapped away with the old version (a second writer would then lock a different
file). The lock file lives beside the folder instead: ``<parent>/.<name>.uvla.lock``, holding the holder's PID,
host and start time so the refusal can name it. ``fcntl.flock`` ties the lock to the open file: the kernel
drops it when the holder ends however it ends (SIGKILL included), so a killed writer leaves no stale lock, and
two opens of the file conflict even inside one process (two threads, or a nested call, are refused too).
Run folders have their own lock (``unified_vla.training.run.lock_run_dir``), inside the run folder, which is
never swapped.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from unified_vla.errors import ConfigError

LOCK_SUFFIX = ".uvla.lock"
_held: set[int] = set()  # the open lock files of this process (closed in forked children)


def lock_file_of(folder: str | os.PathLike) -> Path:
    """Where the lock of ``folder`` lives: beside it, named after it (symlinks resolved, so two spellings of
    one folder share one lock)."""
    folder = Path(folder).resolve()
    return folder.parent / f".{folder.name}{LOCK_SUFFIX}"


@contextmanager
def folder_lock(folder: str | os.PathLike, field: str, doing: str) -> Iterator[None]:
    """Hold ``folder``'s lock for the ``with`` block, or refuse at once with one line: field ``field`` (the
    option that named the folder), the folder, the holder's PID and host, and what it is ``doing``.
    On a file system without ``flock`` (some network mounts) the block runs unlocked, as before."""
    import fcntl
    import json
    import socket
    from datetime import UTC, datetime

    folder = Path(folder)
    lock = lock_file_of(folder)
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)  # close-on-exec: exec'd children never hold it
    except OSError as err:
        raise ConfigError(field, str(folder), f"its lock file {lock} cannot be created ({err.strerror}); "
                          "choose a folder you can write to") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = lock_holder(fd)
        os.close(fd)
        raise ConfigError(field, str(folder), f"is in use by {holder}, which is {doing}; wait for it to end "
                          f"(or stop it) or choose another folder (lock: {lock})") from None
    except OSError:  # no flock here
        os.close(fd)
        fd = None
    if fd is None:
        yield
        return
    os.ftruncate(fd, 0)
    record = {"pid": os.getpid(), "host": socket.gethostname(),
              "since_utc": datetime.now(UTC).isoformat(timespec="seconds")}
    os.write(fd, (json.dumps(record) + "\n").encode())
    _held.add(fd)
    try:
        yield
    finally:
        _held.discard(fd)
        try:
            os.ftruncate(fd, 0)  # no record of a holder that has gone (a killed one's stays, naming its PID)
        finally:
            os.close(fd)


def lock_holder(fd: int) -> str:
    """Who holds the lock, from the record it wrote (it may not have written it yet)."""
    import json
    import socket

    try:
        os.lseek(fd, 0, os.SEEK_SET)
        record = json.loads(os.read(fd, 4096).decode() or "{}")
        pid, host = int(record["pid"]), str(record["host"])
    except (OSError, ValueError, KeyError, TypeError):
        return "another process (it has not written its PID yet)"
    since = f" since {record['since_utc']}" if record.get("since_utc") else ""
    gone = ""
    if host == socket.gethostname() and pid != os.getpid():
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            gone = " (that process has ended: one of its child processes still holds the lock)"
        except PermissionError:
            pass
    return f"PID {pid} on host {host}{since}{gone}"


_registries: list = [_held]  # containers of open lock files (sets of fds, or dicts -> fd) to close in forked children


def close_in_forked_children(registry) -> None:
    """A forked child (an env subprocess, a DataLoader worker) closes the lock files held in ``registry``: a lock
    ends with its holder even if such a child outlives it."""
    _registries.append(registry)


def _close_in_child() -> None:
    for registry in _registries:
        for fd in list(registry.values() if isinstance(registry, dict) else registry):
            try:
                os.close(fd)
            except OSError:
                pass
        registry.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_in_child)
