"""Fault injection through the real CLI: faulty agents, broken scene files, dying workers, bad checkpoints."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app
from scenarios.suites import load_suite

pytestmark = pytest.mark.slow  # started first (tests/conftest.py)

FAULTY = str(Path(__file__).parents[1] / "fixtures" / "faulty_agents.py")
VICTIM = "mini-00003-cut_in"  # the faulty agents fail on scenes whose id contains "cut_in"


def score(out: Path, *args: str) -> dict:
    result = CliRunner().invoke(app, ["score", "--out", str(out), "--format", "json", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _only_victim_failed(data: dict, outcome: str) -> dict:
    assert data["num_scenes"] == 4 and data["outcomes"][outcome] == 1 and data["outcomes"]["scored"] == 3
    (failed,) = data["failed"]
    assert failed["scene_id"] == VICTIM and failed["outcome"] == outcome
    return failed


@pytest.mark.parametrize(
    ("agent", "outcome", "message"),
    [
        ("Raises", "agent_error", "RuntimeError: planner exploded on mini-00003-cut_in"),
        ("ReturnsNaN", "agent_error", "expected finite values"),
        ("ReturnsInf", "agent_error", "expected finite values"),
        ("WrongShape", "agent_error", "shape"),
        ("Absurd", "agent_error", "m from the ego"),
        ("Hangs", "timeout", "longer than 2 s"),
    ],
)
@pytest.mark.parametrize("mode", ["closed-loop", "pseudo"])
def test_a_faulty_agent_costs_only_its_scene(tmp_path, agent, outcome, message, mode):
    data = score(
        tmp_path, "--agent", f"{FAULTY}:{agent}", "--num-scenes", "4", "--batch-size", "4", "--mode", mode,
        "--step-timeout", "2",
    )  # fmt: skip
    failed = _only_victim_failed(data, outcome)
    assert message in failed["error"], failed["error"]
    assert data["epdms"] < 1.0 and data["coverage"] == 0.75


@pytest.fixture
def broken_suite(tmp_path):
    """A copy of the first six mini scenes with four of them damaged in different ways."""
    mini = load_suite("mini")
    root = tmp_path / "suites" / "mini"
    (root / "scenes").mkdir(parents=True)
    manifest = json.loads((mini.root / "manifest.json").read_text())
    manifest["scenes"] = manifest["scenes"][:6]
    manifest["num_scenes"] = 6
    (root / "manifest.json").write_text(json.dumps(manifest))
    for row in manifest["scenes"]:
        shutil.copy(mini.root / row["file"], root / row["file"])
    files = [root / row["file"] for row in manifest["scenes"]]
    data = files[0].read_bytes()
    files[0].write_bytes(data[: len(data) // 2])  # truncated
    files[1].write_bytes(b"")  # empty
    files[2].write_text("these are not the scenes you are looking for")  # foreign
    corrupt = bytearray(files[3].read_bytes())
    corrupt[len(corrupt) // 2 : len(corrupt) // 2 + 64] = b"\xff" * 64  # bytes flipped mid-file
    files[3].write_bytes(bytes(corrupt))
    return tmp_path / "suites", [row["id"] for row in manifest["scenes"]]


def test_damaged_scene_files_are_data_errors_named_in_the_output(tmp_path, broken_suite):
    root, ids = broken_suite
    data = score(tmp_path / "run", "--agent", "constant_velocity", "--root", str(root))
    assert data["num_scenes"] == 6 and data["outcomes"]["data_error"] == 4 and data["outcomes"]["scored"] == 2
    errors = {f["scene_id"]: f["error"] for f in data["failed"]}
    assert set(errors) == set(ids[:4])
    assert "truncated" in errors[ids[0]] and "empty file" in errors[ids[1]]
    assert "not an MCAP file" in errors[ids[2]]
    assert ids[3] in errors[ids[3]] or "corrupt" in errors[ids[3]] or "content hash" in errors[ids[3]]
    for scene_id in ids[:3]:
        assert scene_id in errors[scene_id]  # the message names the file


@pytest.mark.parametrize("agent", ["Exits", "SigKills"])
def test_a_dying_worker_is_retried_once_then_sim_error(tmp_path, agent):
    data = score(tmp_path, "--agent", f"{FAULTY}:{agent}", "--num-scenes", "4", "--batch-size", "2", "--workers", "2")
    failed = _only_victim_failed(data, "sim_error")
    assert "worker process died" in failed["error"] and "2 attempts" in failed["error"]
    import sqlite3

    with sqlite3.connect(tmp_path / "results.sqlite") as db:
        attempts = dict(db.execute("SELECT scene_id, attempts FROM scenes"))
    assert attempts[VICTIM] == 2
    # its batch-mate lost the first attempt with it, and scored on the retry
    assert attempts["mini-00002-merge"] == 2 and attempts["mini-00000-following"] == 1


def _checkpoint_copy(tmp_path: Path) -> Path:
    from agents.metis.checkpoint import DEFAULT_CHECKPOINT

    target = tmp_path / "ckpt"
    shutil.copytree(DEFAULT_CHECKPOINT, target, ignore=shutil.ignore_patterns("train_state"))
    return target


def _truncate(ckpt: Path) -> None:
    weights = ckpt / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])


def _wrong_preset(ckpt: Path) -> None:
    config = json.loads((ckpt / "config.json").read_text())
    config["model"]["depth"] = config["model"]["depth"] + 2
    (ckpt / "config.json").write_text(json.dumps(config))


def _pickle(ckpt: Path) -> None:
    """A pickle renamed to .safetensors, with the digest in config.json updated to match it."""
    import pickle

    from agents.metis.checkpoint import sha256_file

    weights = ckpt / "model.safetensors"
    weights.write_bytes(pickle.dumps({"weights": [1, 2, 3]}))
    config = json.loads((ckpt / "config.json").read_text())
    config["weights"]["sha256"] = sha256_file(weights)
    (ckpt / "config.json").write_text(json.dumps(config))


@pytest.mark.parametrize(
    ("damage", "message"),
    [(_truncate, "sha256: expected"), (_wrong_preset, "missing tensors"), (_pickle, "not a valid safetensors file")],
)
def test_a_bad_checkpoint_fails_before_any_scene_runs(tmp_path, damage, message):
    ckpt = _checkpoint_copy(tmp_path)
    damage(ckpt)
    out = tmp_path / "run"
    result = CliRunner().invoke(
        app, ["score", "--agent", "metis", "--checkpoint", str(ckpt), "--num-scenes", "2", "--out", str(out)]
    )
    assert result.exit_code == 2, result.output
    assert "error:" in result.output and str(ckpt) in result.output and message in result.output
    assert not (out / "results.sqlite").exists()  # nothing ran, nothing was written
