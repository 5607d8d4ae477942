"""Walking runs go through the run machinery: isolated workers, the step deadline, the lock, the store.

Real processes throughout (the CLI in subprocesses, its workers), as for driving runs; the
hostile walkers are in ``tests/fixtures/faulty_walkers.py`` and fail on the crowd walk only.
"""

from __future__ import annotations

import json
import random
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from metis_eval.runs import Execution, ScoreConfig, run
from tests.reliability.kills import kill_at

pytestmark = pytest.mark.slow  # started first (tests/conftest.py)

FAULTY = str(Path(__file__).parents[1] / "fixtures" / "faulty_walkers.py")
CROWD = "citywalk-mini-00004-walk_crowd"  # the faulty walkers' victim: the fifth walk
SCORE = ["score", "--suite", "citywalk-mini", "--num-scenes", "5", "--batch-size", "1", "--workers", "1"]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "metis_eval", *args]


def _strict(text: str):
    """JSON as a strict reader takes it: NaN or Infinity anywhere is an error."""

    def refuse(name: str):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def _walk(out: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        _cli(*SCORE, "--out", str(out), "--format", "json", *args), capture_output=True, timeout=timeout
    )


def _table(run_dir: Path) -> list[tuple]:
    with sqlite3.connect(run_dir / "results.sqlite") as db:
        return db.execute(
            "SELECT config_hash, scene_id, task, outcome, subscores, details, row_sha256 FROM scenes "
            "ORDER BY config_hash, scene_id"
        ).fetchall()


def _only_crowd_failed(data: dict, outcome: str) -> dict:
    assert data["task"] == "walk" and data["num_scenes"] == 5, data
    assert data["outcomes"][outcome] == 1 and data["outcomes"]["scored"] == 4, data["outcomes"]
    (failed,) = data["failed"]
    assert failed["scene_id"] == CROWD and failed["outcome"] == outcome
    return failed


def test_what_a_walker_prints_never_reaches_stdout(tmp_path):
    done = _walk(tmp_path, "--agent", f"{FAULTY}:Prints", "--mode", "pseudo", "--num-scenes", "2")
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    data = _strict(done.stdout.decode())  # nothing but the JSON document, and strict JSON at that
    assert data["mode"] == "open-loop" and data["outcomes"]["scored"] == 2
    assert data["citywalk"]["l2"]["crowd"] is None  # no sample of these two walks is in a crowd: null, not NaN
    log = (tmp_path / "agents.log").read_text()
    for text in ("walker says [step 3] [/] hello", "walker writes to fd 1", "walker writes to fd 2"):
        assert text in log and text in done.stderr.decode()


def test_sys_exit_in_act_is_the_walks_agent_error_and_the_run_goes_on(tmp_path):
    done = _walk(tmp_path, "--agent", f"{FAULTY}:Exits", "--mode", "closed-loop")
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    failed = _only_crowd_failed(_strict(done.stdout.decode()), "agent_error")
    assert failed["error"] == "SystemExit: 0"


def test_a_sleeping_walker_is_ended_by_the_step_timeout(tmp_path):
    start = time.monotonic()
    done = _walk(tmp_path, "--agent", f"{FAULTY}:Sleeps", "--mode", "closed-loop", "--step-timeout", "2")
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    failed = _only_crowd_failed(_strict(done.stdout.decode()), "timeout")
    assert "longer than 2 s" in failed["error"]
    assert time.monotonic() - start < 300  # the walker's hour never ran


def test_the_task_is_checked_both_ways_before_any_scene_runs(tmp_path):
    walker = subprocess.run(
        _cli("score", "--suite", "mini", "--agent", "straight_to_target", "--out", str(tmp_path / "a")),
        capture_output=True,
        timeout=300,
    )
    err = walker.stderr.decode().strip()
    assert walker.returncode == 2 and len(err.splitlines()) == 1, err
    assert "agent straight_to_target walks (urban navigation); suite mini is a driving suite" in err
    driver = subprocess.run(
        _cli("score", "--suite", "citywalk-mini", "--agent", "human", "--out", str(tmp_path / "b")),
        capture_output=True,
        timeout=300,
    )
    err = driver.stderr.decode().strip()
    assert driver.returncode == 2 and "agent human drives; suite citywalk-mini is a walking suite" in err, err
    for out in ("a", "b"):
        assert not (tmp_path / out / "results.sqlite").exists() or not _table(tmp_path / out)


def test_a_walking_run_reports_progress_and_verifies(tmp_path):
    seen: list[tuple[int, int]] = []
    config = ScoreConfig(agent="straight_to_target", suite="citywalk-mini", mode="pseudo", num_scenes=3)
    result = run(config, Execution(workers=1), tmp_path, progress=lambda done, total: seen.append((done, total)))
    assert seen[-1] == (3, 3) and [d for d, _ in seen] == sorted(d for d, _ in seen)  # a tick per walk
    assert [r.task for r in result.rows] == ["walk"] * 3 and len(list((tmp_path / "recordings").glob("*.mcap"))) == 3
    from metis_eval.runs.verify import verify_run

    report = verify_run(tmp_path, rescore=True)
    assert report["ok"], report
    with sqlite3.connect(tmp_path / "results.sqlite") as db:  # a row whose numbers its recording does not hold
        (details,) = db.execute("SELECT details FROM scenes WHERE scene_id LIKE '%00001%'").fetchone()
        data = json.loads(details)
        data["predicted"][0][0][0] += 0.5
        db.execute("UPDATE scenes SET details = ? WHERE scene_id LIKE '%00001%'", (json.dumps(data),))
    report = verify_run(tmp_path, rescore=True)
    problems = report["runs"][0]["problems"]
    assert not report["ok"] and any("does not match its digest" in p or "predicted" in p for p in problems), problems


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "walks"
    done = _walk(out, "--agent", "straight_to_target", "--mode", "closed-loop")
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    return out


def test_kill_9_of_a_walking_run_then_resume_matches_an_uninterrupted_run(tmp_path, uninterrupted):
    # Killed inside the run, counted in its own progress (after two finished walks, then a seeded
    # 0-0.5 s; a walk takes longer): a kill after a fixed 4.5 s came after the whole run on an
    # idle machine (3.8 s), and then there was nothing to resume.
    out = tmp_path / "walks"
    command = _cli(*SCORE, "--out", str(out), "--agent", "straight_to_target", "--mode", "closed-loop")
    assert kill_at(command, out, 2, random.Random(200).uniform(0.0, 0.5)), "the run ended before the kill"
    assert len(_table(out)) < 5, "the kill left no walk to resume"
    done = _walk(out, "--agent", "straight_to_target", "--mode", "closed-loop")
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    assert _table(out) == _table(uninterrupted) and len(_table(out)) == 5  # nothing lost, nothing twice
    whole = _strict(next(uninterrupted.glob("summary-*.json")).read_text())["summary"]
    assert _strict(done.stdout.decode())["rates"] == whole["rates"]
    assert not list((out / "recordings").glob("*.part")), "a resumed run finishes every recording"
