"""The local pool's workers: forked from one fork server, each with the supervisor's environment of its start."""

from __future__ import annotations

import os
from pathlib import Path

from metis_eval.runs import Execution, ScoreConfig, run
from metis_eval.runs.pool import AGENT_LOG

AGENT = f"{Path(__file__).parents[1] / 'fixtures' / 'faulty_agents.py'}:ReportsEnvironment"
MARK = "METIS_EVAL_TEST_MARK"


def _reported(run_dir: Path) -> list[str]:
    return [line for line in (run_dir / AGENT_LOG).read_text().splitlines() if line.startswith(f"{MARK}=")]


def test_a_worker_takes_the_environment_of_its_start_not_the_fork_servers(tmp_path, monkeypatch):
    config = ScoreConfig(agent=AGENT, suite="mini", num_scenes=1, mode="pseudo", record=False)
    monkeypatch.setenv(MARK, "first")
    run(config, Execution(workers=1), tmp_path / "first")  # starts the fork server (if none is up yet)
    monkeypatch.setenv(MARK, "second")
    run(config, Execution(workers=1), tmp_path / "second")
    monkeypatch.delenv(MARK)
    run(config, Execution(workers=1), tmp_path / "third")
    assert _reported(tmp_path / "first") == [f"{MARK}='first'"]
    assert _reported(tmp_path / "second") == [f"{MARK}='second'"]
    assert _reported(tmp_path / "third") == [f"{MARK}=None"]
    assert MARK not in os.environ
