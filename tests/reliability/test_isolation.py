"""Agents cannot reach the driver: agent code runs only in workers, what it starts ends with them,
its deadline is the supervisor's, and a locked run directory is refused before the harness loads.

Real processes throughout: the CLI as a subprocess or through ``CliRunner`` (whose supervisor is
this test process, so a constant of it can be shortened), real worker processes, real signals.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app
from metis_eval.runs import pool
from metis_eval.runs.guard import LOCK_NAME, RunLock

pytestmark = pytest.mark.slow

HOSTILE = str(Path(__file__).parents[1] / "fixtures" / "hostile_agents.py")
ROOT = Path(__file__).parents[2]
QUICK = ("--suite", "mini", "--num-scenes", "2", "--mode", "pseudo", "--no-record", "--format", "json")


def _cli(*args: str, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "metis_eval", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, **(env or {})},
        timeout=timeout,
    )


def _evidence(path: Path) -> list[tuple[str, int, str]]:
    lines = path.read_text().splitlines() if path.exists() else []
    return [(parts[0], int(parts[1]), " ".join(parts[2:])) for parts in (line.split() for line in lines)]


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie waiting for init to reap it is not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_the_driver_never_imports_or_builds_the_agent(tmp_path):
    evidence = tmp_path / "evidence.txt"
    env = {"METIS_EVAL_TEST_EVIDENCE": str(evidence)}
    done = _cli("score", "--agent", f"{HOSTILE}:Loud", "--out", str(tmp_path / "run"), *QUICK, env=env)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)  # what the agent printed at import and in __init__ is not in stdout
    assert data["outcomes"]["scored"] == 2
    assert "printed in __init__" in done.stderr and "printed at import" in done.stderr  # but it is shown
    log = (tmp_path / "run" / "agents.log").read_text()
    assert "printed in __init__" in log
    where = _evidence(evidence)
    assert {w for w, _, _ in where} == {"import", "init"}
    driver = _driver_pid(tmp_path / "run")
    assert driver not in {pid for _, pid, _ in where}, where  # only worker processes ran agent code


def _driver_pid(run_dir: Path) -> int:
    """The pid that held the run directory's lock (the driver writes its own pid there)."""
    return int((run_dir / LOCK_NAME).read_text().split()[0])


def test_a_constructor_that_hangs_is_a_timeout_with_the_run_folder_and_lock_in_place(tmp_path):
    out = tmp_path / "run"
    evidence = tmp_path / "evidence.txt"
    args = [sys.executable, "-m", "metis_eval", "score", "--agent", f"{HOSTILE}:HangsInInit", "--out", str(out)]
    env = {**os.environ, "METIS_EVAL_TEST_EVIDENCE": str(evidence)}
    start = time.monotonic()
    with subprocess.Popen([*args, *QUICK, "--step-timeout", "3"], cwd=ROOT, env=env, stdout=subprocess.PIPE) as proc:
        while not evidence.exists():  # the agent is being built, in a worker
            assert proc.poll() is None and time.monotonic() - start < 120
            time.sleep(0.1)
        assert (out / LOCK_NAME).is_file() and _driver_pid(out) == proc.pid  # locked before the agent is built
        with pytest.raises(Exception, match="another metis-eval process"):
            RunLock(out).__enter__()
        stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0
    data = json.loads(stdout)
    assert data["outcomes"]["timeout"] == 2, data
    assert all("was not built within 3 s" in f["error"] for f in data["failed"]), data["failed"]
    assert time.monotonic() - start < 120  # never the agent's hour


def test_a_constructor_the_alarm_ends_is_a_timeout_too(tmp_path):
    start = time.monotonic()
    args = ["score", "--agent", f"{HOSTILE}:SleepsInInit", "--out", str(tmp_path), *QUICK, "--step-timeout", "2"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["outcomes"]["timeout"] == 2 and "was not built within 2 s" in data["failed"][0]["error"], data
    assert time.monotonic() - start < 90


@pytest.mark.parametrize("how", ["detached", "double-fork", "then-exit"])
def test_what_an_agent_starts_ends_with_its_worker(tmp_path, how):
    evidence = tmp_path / "evidence.txt"
    env = {"METIS_EVAL_TEST_EVIDENCE": str(evidence)}
    start = time.monotonic()
    args = ("--agent", f"{HOSTILE}:SpawnsHelper", "-o", f"how={how}", "--out", str(tmp_path / "run"), *QUICK)
    done = _cli("score", *args, "--batch-size", "1", env=env, timeout=240)
    elapsed = time.monotonic() - start
    # The agent that kills its own worker makes every scene the harness's loss: exit 1, said so.
    assert done.returncode == (1 if how == "then-exit" else 0), done.stderr
    helpers = [int(detail) for where, _, detail in _evidence(evidence) if where == "helper"]
    assert helpers, done.stderr
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in helpers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in helpers if _alive(pid)], f"left behind: {helpers}"
    outcomes = json.loads(done.stdout)["outcomes"]
    if how == "then-exit":  # the agent killed its own worker on every attempt: the harness's loss
        assert outcomes["sim_error"] == 2, outcomes
    else:
        assert outcomes["scored"] == 2, outcomes
    assert elapsed < 200, elapsed  # never the helper's hour (the run itself takes seconds)


@pytest.mark.parametrize("how", ["slot", "idle", "renew"])
def test_an_agent_cannot_switch_its_deadline_off(tmp_path, monkeypatch, how):
    # The supervisor is this process (CliRunner): the harness's allowance between calls, which a
    # forged "idle" report buys, is shortened from 15 minutes so the test can see it run out.
    monkeypatch.setattr(pool, "HARNESS_S", 6.0, raising=False)  # raising=False: the test runs on older trees too
    monkeypatch.setattr(pool, "MAX_CALLS_PER_SCENE", 200, raising=False)
    start = time.monotonic()
    args = ["score", "--agent", f"{HOSTILE}:ResetsDeadline", "-o", f"how={how}", "--out", str(tmp_path), *QUICK]
    result = CliRunner().invoke(app, [*args, "--num-scenes", "1", "--step-timeout", "2"])
    elapsed = time.monotonic() - start
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["outcomes"]["timeout"] == 1, data
    assert elapsed < 90, elapsed  # the agent's loop runs an hour


def test_a_locked_run_directory_is_refused_before_the_harness_is_imported(tmp_path):
    probe = (
        "import sys\n"
        "from metis_eval.cli.main import main\n"
        f"sys.argv = ['metis-eval', 'score', '--agent', 'constant_velocity', '--out', {str(tmp_path)!r}]\n"
        "try:\n"
        "    main()\n"
        "except SystemExit as end:\n"
        "    heavy = [m for m in ('numpy', 'torch', 'scipy', 'shapely', 'metrics', 'agents') if m in sys.modules]\n"
        "    print(end.code, heavy)\n"
    )
    with RunLock(tmp_path):
        done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert done.stdout.strip() == "2 []", (done.stdout, done.stderr)
    (line,) = [line for line in done.stderr.splitlines() if line.strip()]
    assert line.startswith("error: ") and f"pid {os.getpid()}" in line, line
