"""One process per run directory, a row per scene as it finishes, and output an agent cannot corrupt.

Real processes throughout: the CLI in subprocesses, its workers, the kernel's file locks.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

FAULTY = str(Path(__file__).parents[1] / "fixtures" / "faulty_agents.py")
VICTIM = "mini-00003-cut_in"


def cli(*args: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "SDL_VIDEODRIVER": "offscreen"}
    return subprocess.Popen(
        [sys.executable, "-m", "metis_eval", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, **kwargs
    )


def wait_for(condition, seconds: float, what: str):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"gave up after {seconds} s waiting for {what}")


def stored(run_dir: Path) -> dict[str, str]:
    if not (run_dir / "results.sqlite").exists():
        return {}
    with sqlite3.connect(run_dir / "results.sqlite", timeout=10) as db:
        try:
            return dict(db.execute("SELECT scene_id, outcome FROM scenes"))
        except sqlite3.OperationalError:  # the table is not created yet
            return {}


def hold(run_dir: Path, *extra: str) -> subprocess.Popen:
    """A `score` that fails its victim at once and then hangs in every other scene of the batch."""
    return cli(
        "score", "--out", str(run_dir), "--agent", f"{FAULTY}:RaisesThenHangs", "-o", "after=1.0",
        "--num-scenes", "4", "--batch-size", "4", "--step-timeout", "300", "--no-record", *extra,
    )  # fmt: skip


def test_a_second_process_on_a_run_directory_fails_at_once_naming_the_holder(tmp_path):
    first = hold(tmp_path)
    try:
        wait_for(lambda: (tmp_path / ".lock").exists() and (tmp_path / ".lock").read_text().strip(), 60, "the lock")
        holder = (tmp_path / ".lock").read_text().strip()
        start = time.monotonic()
        second = cli("score", "--out", str(tmp_path), "--agent", "constant_velocity", "--num-scenes", "2")
        _, err = second.communicate(timeout=60)
        assert second.returncode != 0
        assert time.monotonic() - start < 30  # at once: it runs no scene (start-up is most of it)
        lines = [line for line in err.decode().splitlines() if line.strip()]
        assert len(lines) == 1 and f"pid {holder}" in lines[0] and str(tmp_path) in lines[0], err.decode()
        assert holder == str(first.pid)
    finally:
        first.kill()
        first.wait()
    # The kernel dropped the lock with its holder: a new run goes ahead.
    again = cli("score", "--out", str(tmp_path / "other"), "--agent", "constant_velocity", "--num-scenes", "1")
    assert again.wait(timeout=120) == 0


HOLD_AND_FORK = """
import os, sys, time
from metis_eval.runs.guard import RunLock
with RunLock(sys.argv[1]):
    child = os.fork()
    if child == 0:  # what a run was starting when it was killed (a subprocess before its exec)
        time.sleep(120)
        os._exit(0)
    print(child, flush=True)
    time.sleep(120)
"""


def test_the_lock_dies_with_its_holder_while_a_child_it_forked_lives_on(tmp_path):
    from metis_eval.runs.guard import RunLock

    holder = subprocess.Popen([sys.executable, "-c", HOLD_AND_FORK, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    child = int(holder.stdout.readline())
    try:
        holder.kill()
        holder.wait()
        os.kill(child, 0)  # the fork still lives (this raises if it does not)
        with RunLock(tmp_path):  # a resume started at once is not refused
            assert (tmp_path / ".lock").is_file()
    finally:
        os.kill(child, signal.SIGKILL)
        holder.stdout.close()


def test_the_lock_is_held_once_per_process_however_the_directory_is_spelled(tmp_path):
    from metis_eval.runs.guard import RunLock

    run_dir, link = tmp_path / "run", tmp_path / "link"
    run_dir.mkdir()
    link.symlink_to(run_dir)
    probe = f"from metis_eval.runs.guard import RunLock\nwith RunLock({str(run_dir)!r}): pass"
    with RunLock(run_dir):
        with RunLock(link / "."):  # re-entered, not a second descriptor (closing one would drop the lock)
            pass
        refused = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
        assert refused.returncode != 0 and f"pid {os.getpid()}" in refused.stderr, refused.stderr
    assert subprocess.run([sys.executable, "-c", probe]).returncode == 0  # released at the outer exit


def test_each_scene_is_committed_as_it_finishes_not_at_the_end_of_its_chunk(tmp_path):
    run = hold(tmp_path)
    try:
        rows = wait_for(lambda: stored(tmp_path), 90, "the failed scene's row")
        assert rows == {VICTIM: "agent_error"}  # the other three are still hanging in the same chunk
        assert run.poll() is None
    finally:
        run.send_signal(signal.SIGKILL)
        run.wait()


def test_workers_do_not_outlive_a_killed_run(tmp_path):
    psutil = pytest.importorskip("psutil")
    run = hold(tmp_path)
    try:
        wait_for(lambda: stored(tmp_path), 90, "the failed scene's row")  # the worker now hangs in the agent
        workers = psutil.Process(run.pid).children(recursive=True)
        assert workers
    finally:
        run.send_signal(signal.SIGKILL)
        run.wait()
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, f"orphaned workers: {[p.pid for p in alive]}"


def test_what_an_agent_prints_never_reaches_stdout(tmp_path):
    run = cli(
        "score", "--out", str(tmp_path), "--agent", f"{FAULTY}:Prints", "--num-scenes", "2", "--batch-size", "2",
        "--mode", "pseudo", "--format", "json",
    )  # fmt: skip
    out, err = run.communicate(timeout=300)
    assert run.returncode == 0, err.decode()[-2000:]
    data = json.loads(out)  # nothing but the JSON document
    assert data["num_scenes"] == 2 and data["outcomes"]["scored"] == 2
    log = (tmp_path / "agents.log").read_text()
    for text in ("agent says [step 5] [/] hello", "agent writes to fd 1", "agent writes to fd 2"):
        assert text in log and text in err.decode()
