"""Round 3 of the hostile test of the real CLI: a scene file that contradicts its manifest, escape
sequences in an agent's text, and a recording whose header names another agent than drove it.

Every test runs the real components: a copied suite on disk, an agent file loaded by
``--agent FILE.py:Class``, ``metis-eval score``, ``replay --rescore`` and ``leaderboard``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app
from scenarios.suites import load_suite
from tests.metis_eval.test_recording import rewrite

pytestmark = pytest.mark.slow  # started first (tests/conftest.py)

QUICK = ("--mode", "pseudo", "--no-record")
CONTROL = ("\x1b", "\x07", "\x9b")  # ESC, BEL and the one-byte C1 CSI


def cli(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args])


# ---- finding 8: a scene file that contradicts its manifest row -----------------------------


def _copy_mini(tmp_path: Path, num: int) -> tuple[Path, dict]:
    """The first ``num`` shipped mini scenes and their manifest, copied under ``tmp_path/suites/mini``."""
    mini = load_suite("mini")
    root = tmp_path / "suites" / "mini"
    (root / "scenes").mkdir(parents=True)
    manifest = json.loads((mini.root / "manifest.json").read_text())
    manifest["scenes"] = manifest["scenes"][:num]
    manifest["num_scenes"] = num
    for row in manifest["scenes"]:
        shutil.copy(mini.root / row["file"], root / row["file"])
    return root, manifest


@pytest.mark.parametrize(
    ("field", "value"),
    [("id", "mini-00001-renamed"), ("type", "cut_in"), ("content_hash", "0" * 64)],
    ids=["id", "type", "content_hash"],
)
def test_a_scene_file_that_contradicts_its_manifest_is_that_scenes_data_error(tmp_path, field, value):
    root, manifest = _copy_mini(tmp_path, 2)
    row = manifest["scenes"][1]
    in_file = row[field]
    row[field] = value  # the file keeps its own id, type and content: the manifest now says otherwise
    (root / "manifest.json").write_text(json.dumps(manifest))
    result = cli(
        "score", "--agent", "constant_velocity", "--root", root.parent, "--num-scenes", "2", *QUICK,
        "--out", tmp_path / "run", "--format", "json",
    )  # fmt: skip
    assert result.exit_code == 0, result.output  # a data error is the data's fault: the run itself succeeds
    data = json.loads(result.stdout)
    assert data["outcomes"]["scored"] == 1 and data["outcomes"]["data_error"] == 1, data["failed"]
    assert data["outcomes"]["sim_error"] == 0
    (failed,) = data["failed"]
    assert failed["scene_id"] == row["id"] and failed["outcome"] == "data_error"
    for needle in (str(root / row["file"]), repr(field), repr(value), repr(in_file), str(root / "manifest.json")):
        assert needle in failed["error"], (needle, failed["error"])


# ---- finding 10a: control characters in an agent's text ------------------------------------

MESSAGE = "\x1b]0;pwned\x07\x1b[31mred\x1b[0m"  # retitles the terminal, then turns it red
ESCAPED = r"\x1b]0;pwned\x07\x1b[31mred\x1b[0m"
NAME = "raises\x1b[2J\x9b31m"  # clears the screen (ESC [ 2 J), then a C1 CSI

AGENTS = f"""
from agents.constant_velocity import ConstantVelocityAgent


class Raises(ConstantVelocityAgent):
    name = {NAME!r}

    def act(self, observation):
        raise RuntimeError({MESSAGE!r})
"""


@pytest.fixture(scope="module")
def agents_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("agents") / "escape_agents.py"
    path.write_text(AGENTS)
    return path


def assert_no_control(text: str, where: str) -> None:
    for char in CONTROL:
        assert char not in text, (where, repr(char), text[:2000])


@pytest.fixture(scope="module")
def escaped_run(agents_file, tmp_path_factory):
    """A real one-scene run whose agent fails with an escape-laden message (recorded, with its report)."""
    out = tmp_path_factory.mktemp("escape-run")
    result = cli("score", "--agent", f"{agents_file}:Raises", "--num-scenes", "1", "--mode", "pseudo", "--out", out)
    return out, result


def test_an_agents_escape_sequences_are_printed_escaped_by_score(escaped_run):
    out, result = escaped_run
    assert result.exit_code == 0, result.output
    assert_no_control(result.stdout, "stdout")
    assert_no_control(result.stderr, "stderr")
    assert f"RuntimeError: {ESCAPED}" in result.stdout
    report = (out / "report.html").read_text(encoding="utf-8")
    assert_no_control(report, "report.html")
    assert ESCAPED in report
    (summary,) = out.glob("summary-*.json")
    assert_no_control(summary.read_text(), summary.name)
    assert json.loads(summary.read_text())["summary"]["failed"][0]["error"] == f"RuntimeError: {ESCAPED}"


def test_replay_prints_a_recorded_agents_escape_sequences_escaped(escaped_run):
    out, _ = escaped_run
    (recording,) = (out / "recordings").glob("*.mcap")
    result = cli("replay", recording)
    assert result.exit_code == 0, result.output
    assert_no_control(result.stdout, "stdout")
    assert_no_control(result.stderr, "stderr")
    assert ESCAPED in result.stdout and r"raises\x1b[2J\x9b31m" in result.stdout


def test_a_leaderboards_reports_and_output_hold_an_agents_escape_sequences_escaped(agents_file, tmp_path):
    config = tmp_path / "board.toml"
    config.write_text(
        "num_scenes = 1\nmodes = ['pseudo']\nrecord = false\n"
        f"[[entries]]\nname = 'esc'\nagent = '{agents_file}:Raises'\n"
    )
    result = cli("leaderboard", config, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert_no_control(result.stdout, "stdout")
    assert_no_control(result.stderr, "stderr")
    for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.html", "esc/report.html"):
        assert_no_control((tmp_path / "out" / name).read_text(encoding="utf-8"), name)
    assert ESCAPED in (tmp_path / "out" / "leaderboard.html").read_text(encoding="utf-8")  # the scene's tooltip


# ---- finding 10b: a recording's header that names another agent ---------------------------


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A real recording: one mini scene scored in pseudo mode by ``metis-eval score``."""
    out = tmp_path_factory.mktemp("recorded")
    result = cli("score", "--agent", "constant_velocity", "--num-scenes", "1", "--mode", "pseudo", "--out", out)
    assert result.exit_code == 0, result.output
    (path,) = (out / "recordings").glob("*.mcap")
    return path


def _edited(topic_wanted: str, change):
    def edit(topic: str, data: bytes) -> bytes:
        if topic != topic_wanted:
            return data
        obj = json.loads(data)
        change(obj)
        return json.dumps(obj).encode()

    return edit


def _rescore(path: Path):
    result = cli("replay", path, "--rescore", "--format", "json")
    return result, json.loads(result.stdout)["rescore"]


@pytest.mark.parametrize(
    ("field", "value"),
    [("agent", "metis"), ("agent_options", {"steps": "16"}), ("checkpoint_sha256", "ab" * 32)],
    ids=["agent", "agent_options", "checkpoint_sha256"],
)
def test_replay_rescore_fails_naming_a_header_agent_field_that_was_rewritten(tmp_path, recorded, field, value):
    untouched, found = _rescore(recorded)
    assert untouched.exit_code == 0 and found["ok"], found
    tampered = tmp_path / "tampered.mcap"
    original = {}

    def change(header: dict) -> None:
        original[field] = header[field]
        header[field] = value

    rewrite(recorded, tampered, _edited("/rollout/header", change))
    result, found = _rescore(tampered)
    assert result.exit_code == 1, result.output
    assert not found["ok"]
    first = found["differences"][0]  # the scores still reproduce: the identity is the only difference
    assert found["differences"] == [first]
    assert first.startswith(f"header.{field}: the header says {value!r}"), first
    assert repr(original[field]) in first, first
    table = cli("replay", tampered, "--rescore")
    assert table.exit_code == 1 and f"header.{field}" in table.stdout, table.output


def test_replay_rescore_fails_when_the_result_records_no_agent(tmp_path, recorded):
    tampered = tmp_path / "anonymous.mcap"
    rewrite(recorded, tampered, _edited("/rollout/result", lambda result: result.pop("agent")))
    result, found = _rescore(tampered)
    assert result.exit_code == 1, result.output
    assert found["differences"][0].startswith("result.agent: expected the agent identity"), found


def test_a_walk_recordings_rewritten_agent_fails_rescore_naming_the_field(tmp_path):
    out = tmp_path / "run"
    args = ("--suite", "citywalk-mini", "--agent", "straight_to_target", "--mode", "pseudo", "--num-scenes", "1")
    assert cli("score", *args, "--out", out).exit_code == 0
    (recorded,) = (out / "recordings").glob("*.mcap")
    assert cli("replay", recorded, "--rescore").exit_code == 0
    tampered = tmp_path / "tampered.mcap"
    rewrite(recorded, tampered, _edited("/walk/header", lambda header: header.update(agent="walking_planner")))
    result = cli("replay", tampered, "--rescore", "--format", "json")
    assert result.exit_code == 1, result.output
    (first, *_) = json.loads(result.stdout)["rescore"]["differences"]
    assert first.startswith("header.agent: the header says 'walking_planner'") and "straight_to_target" in first
