"""A worker's process tree: what an agent starts ends with the worker that started it (Linux).

Each worker leads a session of its own (so its own process group) and is a "child subreaper": a
process an agent starts, and any process that one starts and abandons (a double fork, a
``start_new_session`` daemon), stays in the worker's tree instead of passing to init. When the
worker finishes, or its supervisor ends it, the whole tree is ended: the run never waits for a
helper an agent left behind, and no process outlives the run. On other systems the tree is not
tracked (a process group is still ended).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from pathlib import Path

PR_SET_CHILD_SUBREAPER = 36
MAX_ROUNDS = 50  # a tree that keeps forking while it is stopped round by round (each round stops more)


def lead_own_tree() -> None:
    """Make this process a session leader and a child subreaper (called first thing in a worker)."""
    with contextlib.suppress(OSError):  # already a group leader: keep it
        os.setsid()
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)


def children(pid: int) -> list[int]:
    """The process ids whose parent is ``pid`` (every thread's children), [] if it is gone."""
    found: list[int] = []
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return found
    for task in tasks:
        with contextlib.suppress(OSError, ValueError):
            found += [int(p) for p in (task / "children").read_text().split()]
    return found


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` in the tree (children first, then theirs)."""
    out, frontier = [], [pid]
    while frontier:
        below = [child for parent in frontier for child in children(parent)]
        below = [p for p in below if p not in out]
        out += below
        frontier = below
    return out


def end_descendants(pid: int) -> int:
    """Stop, then kill, every process below ``pid``; returns how many were ended.

    Stopped first, round by round until no new process appears, so none forks a replacement
    while the others are killed; killed while ``pid`` still lives, so none is reparented away.
    """
    stopped: list[int] = []
    for _ in range(MAX_ROUNDS):
        new = [p for p in descendants(pid) if p not in stopped]
        if not new:
            break
        for p in new:
            _signal(p, signal.SIGSTOP)
        stopped += new
    for p in stopped:
        _signal(p, signal.SIGKILL)
    return len(stopped)


def end_tree(pid: int) -> None:
    """End ``pid``, everything below it and its process group (a worker its supervisor ends)."""
    _signal(pid, signal.SIGSTOP)  # it cannot start more while its tree is ended
    end_descendants(pid)
    with contextlib.suppress(OSError):
        os.killpg(pid, signal.SIGKILL)  # a worker leads its own group (lead_own_tree)
    _signal(pid, signal.SIGKILL)


def _signal(pid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.kill(pid, sig)


def end_marked(name: str, value: str) -> int:
    """Kill every process whose environment holds ``name=value``; returns how many.

    What escaped a worker's tree when the worker died abruptly (``os._exit``, a signal): its
    orphans passed to init, but still carry the marker every process the worker started inherits.
    """
    needle = f"{name}={value}".encode()
    ended = 0
    for entry in Path("/proc").iterdir() if sys.platform.startswith("linux") else ():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            environ = (entry / "environ").read_bytes()
        except OSError:  # gone, or another user's
            continue
        if needle in environ.split(b"\0"):
            _signal(int(entry.name), signal.SIGKILL)
            ended += 1
    return ended
