"""kill -9 at seeded random points and resume: the same scores as an uninterrupted run.

The killed run is a real ``metis-eval`` process (and its workers); the resumed run and the
uninterrupted reference are the same command lines run by the CLI in the test's own process,
which reads the killed run's directory as a second process would (a CLI process is about 4 s
of a 2-core machine's CPU before its first scene).
"""

from __future__ import annotations

import json
import random
import sqlite3
import sys
from pathlib import Path

import pytest

from tests.reliability.kills import kill_at

pytestmark = pytest.mark.slow  # started first (tests/conftest.py)

SCENES = 3  # the score run's scenes, one recording each
SCORE = ["score", "--agent", "constant_velocity", "--suite", "mini", "--num-scenes", str(SCENES), "--batch-size", "1"]
BOARD_RECORDINGS = 8  # the leaderboard's: 2 entries x 2 modes x 2 scenes
BOARD = """
name = "kill test"
suites = ["mini"]
modes = ["pseudo", "closed-loop"]
num_scenes = 2
[execution]
workers = 1
batch_size = 1
[[entries]]
name = "CV"
agent = "constant_velocity"
[[entries]]
name = "Human"
agent = "human"
"""


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "metis_eval", *args]


def _in_process(*args: str):
    """The CLI with ``args``, run here; its result, after checking it exited 0."""
    from typer.testing import CliRunner

    from metis_eval.cli.main import app

    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output[-2000:]
    return result


def _table(run_dir: Path) -> list[tuple]:
    with sqlite3.connect(run_dir / "results.sqlite") as db:
        return db.execute(
            "SELECT config_hash, scene_id, outcome, epdms, pdms, subscores, stages, row_sha256 FROM scenes "
            "ORDER BY config_hash, scene_id"
        ).fetchall()


def _committed(run_dir: Path) -> int:
    """Rows a killed run committed: 0 where it had not yet created its store (killed in start-up)."""
    try:
        return len(_table(run_dir)) if (run_dir / "results.sqlite").exists() else 0
    except sqlite3.OperationalError as err:
        if "no such table" not in str(err):
            raise
        return 0


def _kill_point(trial: int, recordings: int) -> tuple[int, float]:
    """A kill point: after how many finished recordings (each count in turn), then a seeded 0-1.5 s more.

    After none it falls in the start-up (imports, the fork server); after some, inside a scene
    or between two.
    """
    return trial % recordings, random.Random(trial).uniform(0.0, 1.5)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole")
    _in_process(*SCORE, "--out", str(out / "score"))
    board = out / "board.toml"
    board.write_text(BOARD)
    _in_process("leaderboard", str(board), "--out", str(out / "board"))
    return out


@pytest.mark.parametrize("trial", range(5))
def test_kill_9_of_score_then_resume_matches_an_uninterrupted_run(tmp_path, uninterrupted, trial):
    out = tmp_path / "score"
    kill_at(_cli(*SCORE, "--out", str(out)), out, *_kill_point(trial, SCENES))
    left = _committed(out)
    finished = json.loads(_in_process(*SCORE, "--out", str(out), "--format", "json").stdout)
    rows = _table(out)
    assert rows == _table(uninterrupted / "score")  # nothing lost, nothing counted twice
    assert len(rows) == SCENES
    assert finished["resumed_scenes"] == left  # the rows the killed run committed, taken as they were
    whole = json.loads(next((uninterrupted / "score").glob("summary-*.json")).read_text())["summary"]
    assert {key: finished[key] for key in whole} == whole  # every figure of the summary, by type and stage too
    assert not list((out / "recordings").glob("*.part")), "a resumed run finishes every recording"


@pytest.mark.parametrize("trial", range(2))
def test_kill_9_of_a_leaderboard_then_resume(tmp_path, uninterrupted, trial):
    board = tmp_path / "board.toml"
    board.write_text(BOARD)
    out = tmp_path / "board"
    kill_at(_cli("leaderboard", str(board), "--out", str(out)), out, *_kill_point(100 + trial, BOARD_RECORDINGS))
    _in_process("leaderboard", str(board), "--out", str(out))
    for entry in ("CV", "Human"):
        assert _table(out / entry) == _table(uninterrupted / "board" / entry)
    assert (out / "leaderboard.md").read_text() == (uninterrupted / "board" / "leaderboard.md").read_text()
