"""One writer per run or sweep folder: an OS file lock held for the life of the process.

Why flock: the kernel drops it when its process dies, SIGKILL included, so a killed run never leaves a
stale lock behind and ``--resume`` after a kill needs no clean-up. The lock file keeps the holder's PID
only so the refusal can name it; the lock itself, not the file's presence, is what counts.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os

from arjax.config import ConfigError

LOCK_NAME = ".lock"


def lock_folder(folder: str, field: str = "out", name: str = LOCK_NAME) -> int:
    """Create ``folder`` if needed and lock it for this process; returns the lock's file descriptor (keep it
    open). Raises ConfigError, in one line, if another process holds the folder or it cannot be written.
    ``name`` is the lock file: the shards of one sweep each lock their own part of the folder."""
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise ConfigError(f"{field}={folder!r} is an existing file, not a folder: choose another --{field}")
    try:
        os.makedirs(folder, exist_ok=True)
        fd = os.open(os.path.join(folder, name), os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise ConfigError(f"{field}={folder!r} cannot be written ({exc.strerror}): choose another --{field}")
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            os.close(fd)
            raise ConfigError(f"{field}={folder!r} cannot be locked ({exc.strerror})")
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise ConfigError(f"{field}={folder!r} is in use by process {holder}: one writer per folder; wait for it "
                          "or stop it, then --resume")
    os.ftruncate(fd, 0)
    os.pwrite(fd, str(os.getpid()).encode(), 0)
    return fd


def unlock_folder(fd: int) -> None:
    os.close(fd)  # closing the descriptor releases the flock


@contextlib.contextmanager
def held_lock(path: str):
    """Hold an exclusive lock on the file ``path`` for the ``with`` block, waiting while another process
    holds it: for a short read-modify-write of a file that several processes add to."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)
