"""benchmarks/turn_diagnostic.py: turning starts, the lateral acceleration given, and its tables."""

import dataclasses

import numpy as np
import pytest

from agents.metis.checkpoint import DEFAULT_CHECKPOINT
from agents.types import EgoStatus, Observation
from scenarios.types import Command
from tests.benchmark_scripts import load_benchmark


@pytest.fixture(scope="module")
def script():
    return load_benchmark("turn_diagnostic")


def test_a_right_turn_scene_turns_right_under_the_right_command(script):
    scenarios, starts = script.suite_starts("mini", 1, ["right_turn"])
    assert [sc.id for sc in scenarios] == ["mini-00007-right_turn"]
    turning = [s for s in starts if s.turning]
    assert turning and all(s.logged_dh < -script.TURNING_RAD for s in turning)
    assert all(s.command == Command.RIGHT for s in turning)
    assert {s.phase for s in turning} <= {"entering", "in the turn"}


def test_phases_split_a_turn_by_how_far_it_has_come(script):
    start = script.Start("s", 20, int(Command.LEFT), logged_dh=1.2, early_dh=0.1, logged_end=np.zeros(3))
    assert start.phase == "entering"
    assert dataclasses.replace(start, early_dh=0.5).phase == "in the turn"
    assert dataclasses.replace(start, logged_dh=0.2).phase == "straight"


def test_the_lateral_acceleration_given_is_the_logs_zero_or_the_agents_estimate(script):
    history = np.array([[-12.0, 0.9, -0.3], [-8.0, 0.4, -0.2], [-4.0, 0.1, -0.1], [0.0, 0.0, 0.0]])
    obs = Observation(None, None, EgoStatus(np.array([8.0, 0.0]), np.array([0.3, 1.9]), 0), history, "x", 0.0, "s")
    given = {name: script.with_lateral(obs, name).ego_status.acceleration for name in script.LATERAL}
    np.testing.assert_allclose(given["logged"], [0.3, 1.9])
    np.testing.assert_allclose(given["zero"], [0.3, 0.0])
    np.testing.assert_allclose(given["history"], [0.3, 8.0 * 0.1 / 0.5])


def test_it_prints_the_census_and_one_gain_row_per_group_and_lateral(script, capsys):
    argv = ["--suite", "mini", "--type", "right_turn", "--num-scenes", "1", "--census", "mini"]
    script.main([*argv, "--checkpoint", str(DEFAULT_CHECKPOINT), "--lateral", "logged", "--lateral", "zero"])
    out = capsys.readouterr().out
    assert "| mini (first 1) |" in out and "| mini |" in out
    for lateral in ("logged", "zero"):
        rows = [line for line in out.splitlines() if f"a_y {lateral} | right turn, command right" in line]
        assert rows, out
        assert all(np.isfinite(float(r.split("|")[7])) for r in rows)  # a turn gain per turning group


def test_a_selection_without_starts_is_refused(script):
    with pytest.raises(SystemExit, match="no scene with a logged start"):
        script.main(["--suite", "mini", "--type", "no_such_type"])
