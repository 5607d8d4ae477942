"""kill -9 of a real ``metis-eval`` process at a point counted in its own progress."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path


def kill_at(command: list[str], out: Path, recordings_done: int, delay: float) -> bool:
    """Run ``command``, and kill -9 its process group ``delay`` s after ``recordings_done`` recordings finished.

    The kill point is counted in the run's own progress (finished ``.mcap`` files under
    ``out``), not in seconds from the start, so it falls where it was meant to (start-up,
    mid-scene, between scenes) however fast the machine is, and no trial waits for a run that
    has already finished. Returns whether the kill landed (False: the run had ended first).
    """
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    while proc.poll() is None and len(list(out.rglob("*.mcap"))) < recordings_done:
        time.sleep(0.05)
    if proc.poll() is None:
        time.sleep(delay)
    killed = proc.poll() is None
    if killed:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    return killed
