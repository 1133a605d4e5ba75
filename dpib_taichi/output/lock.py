"""One run per output folder: an exclusive lock on ``DIR/.dpib.lock`` for the life of a run.

The lock is an ``flock`` on the file (exclusive, non-blocking), which the kernel releases when
its process ends in any way, SIGKILL included: a lock file left by a process that is gone does
not block the next run. The file holds the owner's pid, start time (UTC, ISO 8601) and command
line, so that a refused run can say which run holds the folder. A second run into a locked
folder, with or without ``--force`` or ``--resume``, is refused at once (UsageError, exit 2)
before it reads or writes anything of the folder's run.

Where the file system has no ``flock`` (some network mounts answer ENOLCK or EOPNOTSUPP), the
run goes on without the lock rather than not at all; ``held`` is then False.
"""
from __future__ import annotations

import errno
import fcntl
import os
import sys
import time

from ..errors import UsageError

LOCK_NAME = ".dpib.lock"


def describe_holder(text: str) -> str:
    """'pid N, started at T (command)' from the lock file's text (its lines key=value)."""
    info = dict(line.split("=", 1) for line in text.splitlines() if "=" in line)
    pid = info.get("pid", "?")
    start = info.get("started", "?")
    cmd = info.get("command", "")
    return f"pid {pid}, started at {start}" + (f" ({cmd})" if cmd else "")


def _refusal(folder: str, what: str, text: str) -> UsageError:
    return UsageError(f"--out {folder}: another {what} is using this folder ({describe_holder(text)}); one run "
                      "per output folder: wait for it, stop it, or choose another --out")


def held_by(folder: str, what: str = "run"):
    """Raise the refusal of FolderLock when a live process holds the lock of ``folder``; creates
    nothing (for the checks that refuse a run before its folder is touched)."""
    try:
        fd = os.open(os.path.join(folder, LOCK_NAME), os.O_RDONLY)
    except OSError:
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise _refusal(folder, what, os.pread(fd, 4096, 0).decode("utf-8", "replace")) from None
            return
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


class FolderLock:
    """The exclusive lock of one output folder (the folder must exist); release() or process end
    frees it."""

    def __init__(self, folder: str, what: str = "run"):
        self.path = os.path.join(folder, LOCK_NAME)
        self.fd = None
        self.held = False
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise UsageError(f"--out {folder}: cannot create the lock file {self.path} "
                             f"({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                try:
                    text = os.pread(fd, 4096, 0).decode("utf-8", "replace")
                finally:
                    os.close(fd)
                raise _refusal(folder, what, text) from None
            os.close(fd)  # no flock on this file system: run without the lock
            return
        self.fd = fd
        self.held = True
        prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "python"
        prog = "dpib" if prog in ("__main__.py", "dpib") else prog
        text = (f"pid={os.getpid()}\nstarted={time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n"
                f"command={' '.join([prog] + sys.argv[1:])}\n")
        os.ftruncate(fd, 0)
        os.pwrite(fd, text.encode(), 0)

    def release(self):
        """Free the lock (the file stays: removing it would race with a run taking it)."""
        if self.fd is not None:
            try:
                fcntl.flock(self.fd, fcntl.LOCK_UN)
            finally:
                os.close(self.fd)
            self.fd = None
            self.held = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
