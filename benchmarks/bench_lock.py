"""Why the run lock is a POSIX record lock: how often a killed holder's lock outlives it.

Usage: python benchmarks/bench_lock.py [--kills 300] [--seed 1]

For each kind of lock (``flock``, ``lockf``), ``--kills`` times: a child process takes the lock
on a fresh file and then starts ``/bin/true`` in a loop (as a run starts its fork server and
resource tracker while it holds the lock); after a seeded 1-50 ms it is killed with ``killpg``
and reaped, and this process tries the lock at once, then every 0.5 ms until it gets it. A
``flock`` belongs to the open file, which every forked child shares until its ``exec``, so a
kill between ``vfork`` and ``exec`` leaves the dying child holding it for a moment; a record
lock belongs to the process alone. Prints, per kind, how many kills left the lock held and for
how long at most. Linux (``vfork`` in subprocess, ``killpg``).
"""

from __future__ import annotations

import argparse
import fcntl
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HOLDER = """
import fcntl, os, subprocess, sys
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
(fcntl.flock if sys.argv[2] == "flock" else fcntl.lockf)(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
os.write(1, b"x")
while True:
    subprocess.run(["/bin/true"])
"""
LOCKS = {"flock": fcntl.flock, "lockf": fcntl.lockf}


def held_for(path: Path, kind: str) -> float | None:
    """Seconds until this process gets ``kind`` of lock on ``path``; None if it got it at once."""
    fd = os.open(path, os.O_RDWR)
    start, waited = time.monotonic(), False
    try:
        while True:
            try:
                LOCKS[kind](fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return time.monotonic() - start if waited else None
            except OSError:  # BlockingIOError (flock) or PermissionError (lockf): held
                waited = True
                time.sleep(0.0005)
    finally:
        os.close(fd)


def kill_once(path: Path, kind: str, delay: float) -> float | None:
    """Start a holder of ``path``, kill its process group ``delay`` s after it locked, then try the lock."""
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(path), kind], stdout=subprocess.PIPE, start_new_session=True
    )
    holder.stdout.read(1)  # it holds the lock
    time.sleep(delay)
    os.killpg(holder.pid, signal.SIGKILL)
    holder.wait()
    holder.stdout.close()
    return held_for(path, kind)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=300)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for kind in LOCKS:
            rng = random.Random(args.seed)
            holds = [kill_once(Path(tmp) / f"{kind}-{i}", kind, rng.uniform(0.001, 0.05)) for i in range(args.kills)]
            held = [h for h in holds if h is not None]
            longest = f"{max(held) * 1000:.1f} ms" if held else "-"
            print(f"{kind}: held after its holder was reaped in {len(held)} of {args.kills} kills; longest {longest}")


if __name__ == "__main__":
    main()
