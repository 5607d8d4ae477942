"""One process per run directory: an exclusive POSIX record lock on ``<run_dir>/.lock``.

The kernel drops the lock when its holder dies, so a ``kill -9`` never leaves a stale lock, and
the file names the holder's process id for the error a second process gets. The lock is
re-entrant within a process (the CLI takes it before its heavy imports, then the run takes it
again), and this module imports nothing heavy, so a second process is refused at once.

A record lock (``lockf``), not ``flock``: a ``flock`` belongs to the open file, which every
``fork`` shares, so a child the run was starting when it was killed (between ``vfork`` and
``exec`` of a subprocess, the fork server's included) held the lock for some milliseconds after
the run itself had been reaped, and a resume started at once was refused. A record lock belongs
to the process alone. Its one hazard is that closing *any* descriptor of the file drops it, so a
process opens the file once (:data:`_HELD`, keyed by the directory's inode, not its spelling).
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from metis_eval.names import safe_name

LOCK_NAME = ".lock"
_HELD: dict[tuple[int, int], list[int]] = {}  # the run directory's (device, inode) -> [file descriptor, depth]


class RunLockedError(RuntimeError):
    """Another process holds the run directory."""


class RunLock:
    """An exclusive lock on a run directory, held for the whole run.

    Args:
        run_dir: The run directory (created if missing).

    Raises:
        RunLockedError: On entry, at once, if another process holds it (naming its process id).
    """

    def __init__(self, run_dir: str | os.PathLike) -> None:
        self.run_dir = Path(run_dir)
        self._key: tuple[int, int] | None = None
        self._created = False  # this lock made the directory

    def __enter__(self) -> RunLock:
        self._created = not self.run_dir.exists()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        stat = self.run_dir.stat()
        key = (stat.st_dev, stat.st_ino)
        if key in _HELD:  # this process holds it already (closing a second descriptor would drop the lock)
            _HELD[key][1] += 1
            self._key = key
            return self
        fd = os.open(self.run_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno not in (errno.EACCES, errno.EAGAIN):  # held elsewhere is one of these two
                os.close(fd)
                raise
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunLockedError(
                f"{self.run_dir}: another metis-eval process (pid {holder}) is running in this run directory; "
                "wait for it to finish or choose another directory"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        _HELD[key] = [fd, 1]
        self._key = key
        return self

    def __exit__(self, *exc) -> None:
        key, self._key = self._key, None
        if key is None:
            return
        held = _HELD[key]
        held[1] -= 1
        if held[1] == 0:
            del _HELD[key]
            if self._created and [p.name for p in self.run_dir.iterdir()] == [LOCK_NAME]:
                (self.run_dir / LOCK_NAME).unlink()  # refused before anything was written: leave no trace
                self.run_dir.rmdir()
            fcntl.lockf(held[0], fcntl.LOCK_UN)
            os.close(held[0])


def run_dir_name(agent: str, suite: str, mode: str) -> Path:
    """``runs/<agent>-<suite>-<mode>`` with a file-safe agent name (the default run directory)."""
    return Path("runs") / safe_name(f"{Path(agent).stem}-{suite}-{mode}")
