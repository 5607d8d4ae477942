"""NAVSIM's protocols and traffic modes end to end: suite defaults, one-stage scoring, NAVSIM's
reactive IDM in both modes, exact re-scoring of their recordings, and the labels on every output."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from agents import make_agent
from metis_eval.cli.main import app
from metis_eval.leaderboard import LeaderboardConfigError, load_leaderboard
from metis_eval.recording import McapRecorder, read_recording, rescore
from metis_eval.rollout import RolloutOptions, run_scenes
from metis_eval.runs import ScoreConfig
from metrics.aggregate import epdms
from scenarios.suites import load_suite

SCENE = "mini-00003-cut_in"


@pytest.fixture(scope="module")
def scene():
    return load_suite("mini").load(SCENE)


@pytest.mark.parametrize(
    ("suite", "mode", "protocol", "traffic"),
    [
        ("navtest", "pseudo", "one-stage", "log"),
        ("navhard", "pseudo", "two-stage", "navsim-idm"),
        ("mini", "pseudo", "two-stage", "log"),
        ("navtrain", "pseudo", "one-stage", "log"),
        ("navtest", "closed-loop", "two-stage", "log"),
        ("navhard", "closed-loop", "two-stage", "navsim-idm"),
    ],
)
def test_each_suite_carries_its_navsim_protocol(suite, mode, protocol, traffic):
    config = ScoreConfig(agent="human", suite=suite, mode=mode)
    assert (config.protocol, config.traffic) == (protocol, traffic)
    override = ScoreConfig(agent="human", suite=suite, mode=mode, traffic="reactive")
    assert override.traffic == "reactive" and override.config_hash("") != config.config_hash("")


def test_closed_loop_has_no_one_stage_protocol_and_bad_names_are_refused():
    with pytest.raises(ValueError, match="closed loop always drives two stages"):
        ScoreConfig(agent="human", suite="navtest", mode="closed-loop", protocol="one-stage")
    with pytest.raises(ValueError, match="traffic: expected one of"):
        ScoreConfig(agent="human", traffic="idm")
    with pytest.raises(ValueError, match="protocol: expected one of"):
        ScoreConfig(agent="human", mode="pseudo", protocol="three-stage")
    with pytest.raises(ValueError, match="lqr: expected one of"):
        ScoreConfig(agent="human", lqr="textbook")


def test_one_stage_scores_the_t0_frame_with_its_ec_pair(scene):
    (result,) = run_scenes(
        make_agent("constant_velocity"), [scene], RolloutOptions(mode="pseudo", protocol="one-stage")
    )
    assert result.scored and result.protocol == "one-stage" and len(result.stages) == 1
    orig = result.detail.frames["orig"]
    assert set(result.detail.frames) == {"orig", "prev"}
    assert result.epdms == orig.epdms == pytest.approx(float(epdms(orig.subscores)))  # EC included: over 16
    assert "ec" in result.subscores and result.subscores == orig.subscores
    (two,) = run_scenes(make_agent("constant_velocity"), [scene], RolloutOptions(mode="pseudo"))
    assert two.protocol == "two-stage" and len(two.stages) == 2
    assert two.detail.frames["orig"].subscores == orig.subscores  # the same t0 frame, scored the same


@pytest.mark.parametrize("mode", ["pseudo", "closed-loop"])
def test_navsim_idm_traffic_drives_and_its_recordings_rescore_exactly(tmp_path, scene, mode):
    recorder = McapRecorder(tmp_path, suite="mini")
    options = RolloutOptions(mode=mode, traffic="navsim-idm", batch_size=1)
    (result,) = run_scenes(make_agent("pdm_closed"), [scene], options, [recorder])
    assert result.scored and result.traffic == "navsim-idm", result.error
    recording = read_recording(recorder.paths[0])
    assert recording.header["traffic"] == "navsim-idm" and recording.header["protocol"] == "two-stage"
    assert recording.header["options"]["lqr"] == "navsim"
    found = rescore(recording)
    assert found.ok, found.differences[:5]
    (log,) = run_scenes(make_agent("pdm_closed"), [scene], RolloutOptions(mode=mode, traffic="log"))
    assert log.epdms != result.epdms  # the traffic really reacted


def test_cli_json_and_table_say_which_protocol_and_traffic(tmp_path):
    args = ["score", "--agent", "constant_velocity", "--suite", "mini", "--num-scenes", "1", "--mode", "pseudo"]
    result = CliRunner().invoke(app, [*args, "--protocol", "one-stage", "--out", str(tmp_path), "--format", "json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert (data["mode"], data["protocol"], data["traffic"], data["lqr"]) == ("pseudo", "one-stage", "log", "navsim")
    table = CliRunner().invoke(app, [*args, "--protocol", "one-stage", "--out", str(tmp_path)])
    assert "pseudo, one-stage, log traffic" in table.stdout
    bad = CliRunner().invoke(app, [*args, "--traffic", "idm", "--out", str(tmp_path / "bad")])
    assert bad.exit_code != 0 and "traffic: expected one of" in bad.output


def test_leaderboard_configs_override_protocol_and_traffic(tmp_path):
    config = tmp_path / "board.toml"
    config.write_text(
        'suites = ["navtest", "navhard"]\nmodes = ["pseudo", "closed-loop"]\ntraffic = "reactive"\n'
        'protocol = "two-stage"\nlqr = "corrected"\n[[entries]]\nname = "h"\nagent = "human"\n'
    )
    cells = load_leaderboard(config).cells()
    assert {(c.suite, c.mode, c.protocol, c.traffic, c.lqr) for *_, c in cells} == {
        ("navtest", "pseudo", "two-stage", "reactive", "corrected"),
        ("navtest", "closed-loop", "two-stage", "reactive", "corrected"),
        ("navhard", "pseudo", "two-stage", "reactive", "corrected"),
        ("navhard", "closed-loop", "two-stage", "reactive", "corrected"),
    }
    defaults = tmp_path / "defaults.toml"
    defaults.write_text(
        'suites = ["navtest", "navhard"]\nmodes = ["pseudo"]\n[[entries]]\nname = "h"\nagent = "human"\n'
    )
    assert [(c.protocol, c.traffic) for *_, c in load_leaderboard(defaults).cells()] == [
        ("one-stage", "log"),
        ("two-stage", "navsim-idm"),
    ]
    typo = tmp_path / "typo.toml"
    typo.write_text('protocl = "one-stage"\n[[entries]]\nname = "h"\nagent = "human"\n')
    with pytest.raises(LeaderboardConfigError, match="did you mean 'protocol'"):
        load_leaderboard(typo)


def test_step_scores_change_no_scored_number_so_not_the_config_hash(tmp_path):
    assert ScoreConfig(agent="human", step_scores=True).config_hash("") == ScoreConfig(agent="human").config_hash("")
    config = tmp_path / "board.toml"
    config.write_text('[[entries]]\nname = "h"\nagent = "human"\nstep_scores = true\n')
    assert all(c.step_scores for *_, c in load_leaderboard(config).cells())
    config.write_text('[[entries]]\nname = "h"\nagent = "human"\nstep_scores = "yes"\n')
    with pytest.raises(LeaderboardConfigError, match="step_scores: expected true or false"):
        load_leaderboard(config)
