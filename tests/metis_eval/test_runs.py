"""Scoring runs: the CLI end to end, JSON keys, failing agents, verify, leaderboards.

Resuming after kill -9 is tests/reliability/test_resume.py; the local and Ray backends giving the
same rows, summaries and config hashes is tests/reliability/test_determinism.py.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app
from metis_eval.leaderboard import LeaderboardConfigError, load_leaderboard
from metis_eval.runs import Execution, ResultStore, ScoreConfig, run
from metis_eval.runs.summary import bootstrap_ci

pytestmark = pytest.mark.slow  # started first (tests/conftest.py)

FAULTY = str(Path(__file__).parents[1] / "fixtures" / "faulty_agents.py")
KEYS = {"epdms", "pdms", "coverage", "num_scenes", "outcomes", "subscores"}
SUBSCORES = {"nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec"}


def score(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(app, ["score", *args])
    return result.exit_code, result.stdout, result.output


@pytest.mark.parametrize("mode", ["pseudo", "closed-loop"])
def test_score_cli_end_to_end_json(tmp_path, mode):
    code, stdout, output = score(
        "--agent", "constant_velocity", "--suite", "mini", "--num-scenes", "3", "--mode", mode,
        "--out", str(tmp_path), "--batch-size", "2", "--format", "json",
    )  # fmt: skip
    assert code == 0, output
    data = json.loads(stdout)
    assert set(data) >= KEYS and set(data["subscores"]) == SUBSCORES
    assert data["num_scenes"] == 3 and data["coverage"] == 1.0 and data["outcomes"]["scored"] == 3
    for value in [data["epdms"], data["pdms"], data["coverage"], *data["subscores"].values()]:
        assert 0.0 <= value <= 1.0
    assert len(list((tmp_path / "recordings").glob(f"*.{mode}.mcap"))) == 3
    code, stdout, output = score(
        "--agent", "constant_velocity", "--suite", "mini", "--num-scenes", "3", "--mode", mode,
        "--out", str(tmp_path), "--format", "table",
    )  # fmt: skip
    assert code == 0 and "resumed: 3 scenes" in output and "EPDMS" in stdout and "coverage" in stdout


def test_a_failing_agent_counts_as_zero_and_is_listed(tmp_path):
    args = ["--suite", "mini", "--num-scenes", "4", "--batch-size", "4", "--format", "json"]
    code, stdout, output = score("--agent", "constant_velocity", "--out", str(tmp_path / "cv"), *args)
    assert code == 0, output
    clean = json.loads(stdout)
    code, stdout, output = score("--agent", f"{FAULTY}:Raises", "--out", str(tmp_path / "bad"), *args)
    assert code == 0, output
    bad = json.loads(stdout)
    assert bad["outcomes"]["agent_error"] == 1 and bad["num_scenes"] == 4 and bad["coverage"] == 0.75
    assert bad["failed"][0]["scene_id"] == "mini-00003-cut_in"
    assert "planner exploded" in bad["failed"][0]["error"]
    # the other three scenes are driven exactly as constant velocity drives them
    cut_in = clean["by_type"]["cut_in"]["epdms"]
    assert bad["epdms"] == pytest.approx(clean["epdms"] - cut_in / 4, abs=1e-12)
    assert bad["epdms"] <= clean["epdms"]


def _row_values(result):
    return [(r.scene_id, r.outcome, r.epdms, r.pdms, r.subscores, r.stages, r.digest()) for r in result.rows]


def test_verify_passes_a_clean_run_and_names_a_tampered_row(tmp_path):
    code, _, output = score("--agent", "constant_velocity", "--num-scenes", "3", "--out", str(tmp_path))
    assert code == 0, output
    ok = CliRunner().invoke(app, ["verify", str(tmp_path), "--rescore", "--format", "json"])
    assert ok.exit_code == 0, ok.output
    assert json.loads(ok.stdout)["ok"] is True
    with sqlite3.connect(tmp_path / "results.sqlite") as db:
        db.execute("UPDATE scenes SET epdms = 0.99 WHERE scene_id = 'mini-00001-lane_change'")
    bad = CliRunner().invoke(app, ["verify", str(tmp_path), "--format", "json"])
    assert bad.exit_code == 1
    problems = json.loads(bad.stdout)["runs"][0]["problems"]
    assert "mini-00001-lane_change" in problems[0] and "does not match its digest" in problems[0]
    missing = CliRunner().invoke(app, ["verify", str(tmp_path / "nothing")])
    assert missing.exit_code == 2 and "not a run directory" in missing.output


def test_rows_are_committed_once(tmp_path):
    config = ScoreConfig(agent="constant_velocity", num_scenes=2, record=False)
    first = run(config, Execution(isolate=False), tmp_path)
    again = run(config, Execution(isolate=False, batch_size=1), tmp_path)
    assert again.skipped == 2 and _row_values(first) == _row_values(again)
    with ResultStore(tmp_path) as store:
        assert store.put(first.rows[0]) is False  # a duplicate is refused, never counted twice
        assert len(store.rows(first.config_hash)) == 2


def test_bootstrap_interval_brackets_the_mean():
    values = [0.0, 0.2, 0.4, 0.9, 1.0, 0.5]
    low, high = bootstrap_ci(values)
    assert low < sum(values) / len(values) < high
    assert bootstrap_ci(values) == (low, high)  # seeded
    assert bootstrap_ci([0.7] * 5) == (pytest.approx(0.7), pytest.approx(0.7))


LEADERBOARD = """
name = "test"
suites = ["mini"]
modes = ["pseudo", "closed-loop"]
num_scenes = 2
[execution]
workers = 1
batch_size = 2
[[entries]]
name = "CV"
agent = "constant_velocity"
[[entries]]
name = "Metis oracle"
agent = "metis"
options = {{ steps = 1, num_samples = 2, selection = "oracle_ade" }}
[[entries]]
name = "../escape"
agent = "human"
"""


def test_leaderboard_writes_every_report_and_marks_oracles(tmp_path):
    config = tmp_path / "board.toml"
    config.write_text(LEADERBOARD.format())
    result = CliRunner().invoke(app, ["leaderboard", str(config), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    out = tmp_path / "out"
    for ext in ("md", "csv", "json", "html"):
        assert (out / f"leaderboard.{ext}").stat().st_size > 200
    markdown = (out / "leaderboard.md").read_text()
    assert "Metis oracle \u2020" in markdown and "oracle best-of-N" in markdown
    assert "**" in markdown and "[" in markdown  # best values bold, intervals shown
    html = (out / "leaderboard.html").read_text()
    assert html.count("data:image/png;base64,") == 2  # one figure per suite x mode
    cells = json.loads((out / "leaderboard.json").read_text())["cells"]
    assert len(cells) == 6 and {c["oracle"] for c in cells} == {True, False}
    assert not (tmp_path / "escape").exists() and (out / "_escape").is_dir()  # names cannot leave out/
    again = CliRunner().invoke(app, ["leaderboard", str(config), "--out", str(out)])
    assert again.exit_code == 0 and (out / "leaderboard.md").read_text() == markdown  # resumed, same table


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[[entries]]\nname='a'\nagnet='human'\n", "unknown field 'agnet'; did you mean 'agent'"),
        ("suites=['mini']\n", "expected at least one [[entries]]"),
        ("[[entries]]\nname='a'\nagent='human'\n[[entries]]\nname='a'\nagent='human'\n", "names must be unique"),
        ("modes=['closed']\n[[entries]]\nname='a'\nagent='human'\n", "modes: expected 'pseudo' or 'closed-loop'"),
        ("[execution]\nworkers=0\n[[entries]]\nname='a'\nagent='human'\n", "must be at least 1"),
        ("name = [", "not valid TOML"),
    ],
)
def test_bad_leaderboard_configs_name_the_field(tmp_path, text, message):
    config = tmp_path / "bad.toml"
    config.write_text(text)
    with pytest.raises(LeaderboardConfigError, match=message.replace("[", r"\[").replace("]", r"\]")) as err:
        load_leaderboard(config)
    assert str(config) in str(err.value)
