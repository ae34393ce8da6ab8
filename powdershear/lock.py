"""One writer per output folder: an advisory lock (``fcntl.flock``) on a lock file that holds the
holder's pid, host and start time.

The operating system releases a ``flock`` when its process ends, however it ends (kill -9
included), so the lock itself never goes stale; the lock *file* does stay, with the dead holder's
pid in it. Taking the lock then succeeds, and :class:`FolderLock` says on stderr whose lock it
took over. A live holder makes a second writer fail at once with a one-line
:class:`~powdershear.ParameterError` naming the folder and the holder. A file system without
``flock`` (some parallel ones) is used unlocked, and said so.
"""

from __future__ import annotations

import errno
import os
import socket
import sys
import time
from pathlib import Path

from powdershear.validation import ParameterError

__all__ = ["FolderLock"]


class FolderLock:
    """``with FolderLock(folder, ".run.lock", what="md run", name="out"): ...``

    ``notes`` collects what the lock said (a stale lock taken over, no locking available), for
    a run's summary. ``name`` is the parameter blamed when the folder is busy.
    """

    def __init__(self, folder, filename: str = ".lock", what: str = "run", name: str = "out",
                 report=None):
        self.folder = Path(folder)
        self.path = self.folder / filename
        self.what, self.name = what, name
        self.notes: list[str] = []
        self._fd: int | None = None
        self._report = report if report is not None else _stderr

    def acquire(self) -> FolderLock:
        import fcntl

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                holder = _read(fd)
                os.close(fd)
                raise ParameterError(
                    self.name, str(self.folder), f"a folder no other {self.what} is writing to",
                    f"in use by another {self.what}, {_describe(holder)} (lock file "
                    f"{self.path}); wait for it to end or choose another folder") from None
            if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                self._say(f"{self.path}: this file system has no file locks; "
                          f"{self.folder} is used unlocked")
                os.close(fd)
                return self
            os.close(fd)
            raise
        previous = _read(fd)
        if previous.get("pid") is not None:
            self._say(f"took over the stale lock {self.path} of {_describe(previous)}, which "
                      "ended without releasing it")
        me = f"pid {os.getpid()}\nhost {socket.gethostname()}\nsince {time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n"
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, me.encode(), 0)
        except OSError as e:  # a full disk: the lock holds all the same, only its note is lost
            if e.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
                os.close(fd)
                raise
        self._fd = fd
        return self

    def release(self) -> None:
        """Empty the lock file (a later holder finds no stale note) and release the lock."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass
        os.close(fd)  # closing the only descriptor releases the flock

    close = release

    def _say(self, text: str) -> None:
        self.notes.append(text)
        self._report(f"{self.what}: {text}")

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> bool:
        self.release()
        return False


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _read(fd: int) -> dict:
    try:
        raw = os.pread(fd, 4096, 0).decode(errors="replace")
    except OSError:
        return {}
    out: dict = {}
    for line in raw.splitlines():
        key, _, value = line.partition(" ")
        if key in ("pid", "host", "since") and value:
            out[key] = value.strip()
    return out


def _describe(holder: dict) -> str:
    if not holder.get("pid"):
        return "a process that left no pid"
    text = f"pid {holder['pid']}"
    if holder.get("host"):
        text += f" on {holder['host']}"
    if holder.get("since"):
        text += f" since {holder['since']}"
    return text
