"""A resumed run retries what failed for reasons that can go away, and never reuses another suite's rows."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from typer.testing import CliRunner

from metis_eval.cli.main import app
from metis_eval.runs import Execution, ScoreConfig, run
from metis_eval.runs.store import SceneRow, scenes_to_rerun
from scenarios.suites import load_suite
from tests.reliability.test_faults import broken_suite  # noqa: F401 - the fixture

FAULTY = str(Path(__file__).parents[1] / "fixtures" / "faulty_agents.py")
VICTIM = "mini-00003-cut_in"


def score(out: Path, *args: str) -> dict:
    result = CliRunner().invoke(app, ["score", "--out", str(out), "--format", "json", "--no-record", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_a_resumed_run_retries_its_sim_errors(tmp_path):
    deaths = tmp_path / "deaths.txt"
    args = ("--agent", f"{FAULTY}:DiesUntil", "-o", f"count_file={deaths}", "--num-scenes", "4", "--batch-size", "2")
    first = score(tmp_path / "run", *args)
    assert first["outcomes"]["sim_error"] == 1 and deaths.read_text().count("died") == 2
    second = score(tmp_path / "run", *args)  # the same command: the fault has gone away
    assert second["outcomes"]["scored"] == 4 and second["resumed_scenes"] == 3


def test_repaired_scene_files_are_retried_and_root_is_part_of_the_key(tmp_path, broken_suite):  # noqa: F811
    root, ids = broken_suite
    first = score(tmp_path / "run", "--agent", "constant_velocity", "--root", str(root))
    assert first["outcomes"]["data_error"] == 4
    mini = load_suite("mini")
    for scene_id in ids[:4]:
        shutil.copy(mini.path(scene_id), load_suite("mini", root).path(scene_id))
    second = score(tmp_path / "run", "--agent", "constant_velocity", "--root", str(root))
    assert second["outcomes"]["scored"] == 6 and second["resumed_scenes"] == 2
    assert second["config_hash"] == first["config_hash"]  # same suite, same key: the rows were retried
    default = score(tmp_path / "run", "--agent", "constant_velocity", "--num-scenes", "6")
    assert default["config_hash"] != first["config_hash"] and default["resumed_scenes"] == 0


def test_retry_failed_reruns_every_failed_row(tmp_path):
    args = ("--agent", f"{FAULTY}:Raises", "--num-scenes", "4", "--batch-size", "4", "--mode", "pseudo")
    first = score(tmp_path, *args)
    assert first["outcomes"]["agent_error"] == 1
    again = score(tmp_path, *args)
    assert again["retried_scenes"] == 0 and again["resumed_scenes"] == 4  # an agent's own error is kept
    forced = score(tmp_path, *args, "--retry-failed")
    assert forced["retried_scenes"] == 1 and forced["resumed_scenes"] == 3
    assert forced["outcomes"]["agent_error"] == 1  # it ran again, and failed again


def test_retry_failed_in_the_library_too(tmp_path):
    config = ScoreConfig(agent=f"{FAULTY}:Raises", num_scenes=4, record=False, mode="pseudo")
    execution = Execution(isolate=False, batch_size=4)
    run(config, execution, tmp_path)
    assert run(config, execution, tmp_path).retried == 0
    assert run(config, execution, tmp_path, retry_failed=True).retried == 1


def _row(scene_id: str, outcome: str, file_sha256: str = "f0") -> SceneRow:
    return SceneRow(
        "h", scene_id, "t", "c", file_sha256, "", "a", "mini", "pseudo", "log", "two-stage", outcome, "", 0.0, 0.0,
        {}, (), "", 1, 0.0,
    )  # fmt: skip


def test_which_rows_a_resumed_run_reruns():
    rows = [
        _row("scored", "scored"),
        _row("sim", "sim_error"),
        _row("slow", "timeout"),
        _row("agent", "agent_error"),
        _row("broken", "data_error", "old"),
        _row("still_broken", "data_error", "same"),
    ]
    files = {"broken": "new", "still_broken": "same"}
    assert scenes_to_rerun(rows, files) == {"sim", "slow", "broken"}
    assert scenes_to_rerun(rows, files, retry_failed=True) == {"sim", "slow", "broken", "agent", "still_broken"}


def test_the_key_names_the_scenes_and_the_root(tmp_path):
    config = ScoreConfig(agent="human")
    assert config.config_hash("", "scenes-a") != config.config_hash("", "scenes-b")
    assert ScoreConfig(agent="human", root=str(tmp_path)).config_hash("") != config.config_hash("")
