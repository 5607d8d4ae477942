"""The step timeout holds against agents that fight it: enforced from outside the agent's process."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app
from metis_eval.runs import ScoreConfig

pytestmark = pytest.mark.slow  # started first (tests/conftest.py)

FAULTY = str(Path(__file__).parents[1] / "fixtures" / "faulty_agents.py")
VICTIM = "mini-00003-cut_in"


def score(out: Path, *args: str) -> dict:
    result = CliRunner().invoke(app, ["score", "--out", str(out), "--format", "json", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.mark.parametrize(
    ("agent", "message"),
    [
        ("SwallowsTimeout", "worker was ended"),  # catches the in-process alarm and plans on for 8 s
        ("MasksAlarm", "worker was ended"),  # the alarm never arrives (as for C code that blocks signals)
        ("HangsInReset", "to reset"),  # reset() is an agent call too
    ],
)
def test_an_agent_cannot_defeat_the_step_timeout(tmp_path, agent, message):
    start = time.monotonic()
    data = score(
        tmp_path, "--agent", f"{FAULTY}:{agent}", "--num-scenes", "4", "--batch-size", "2", "--mode", "pseudo",
        "--step-timeout", "2",
    )  # fmt: skip
    elapsed = time.monotonic() - start
    assert data["outcomes"]["timeout"] == 1 and data["outcomes"]["scored"] == 3, data
    (failed,) = data["failed"]
    assert failed["scene_id"] == VICTIM and failed["outcome"] == "timeout"
    assert message in failed["error"], failed["error"]
    # Batch 2, then the victim alone: two deadlines of 2 s and a 1 s grace each, never the agent's
    # 8 s per frame (12 frames) or its hour.
    assert elapsed < 60, elapsed


@pytest.mark.parametrize("seconds", [math.inf, math.nan, 0.0, -1.0])
def test_only_finite_positive_timeouts_are_accepted(seconds):
    with pytest.raises(ValueError, match="finite seconds > 0"):
        ScoreConfig(agent="constant_velocity", step_timeout=seconds)


def test_an_infinite_timeout_on_the_cli_is_one_clear_error(tmp_path):
    result = CliRunner().invoke(app, ["score", "--out", str(tmp_path), "--agent", "human", "--step-timeout", "inf"])
    assert result.exit_code != 0
    assert "step_timeout" in result.output and "finite" in result.output
    assert "Traceback" not in result.output
