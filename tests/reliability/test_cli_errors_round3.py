"""A hostile user of the real CLI, round 3: every refusal is one ``error:`` line and exit 2.

- a step timeout past :data:`metis_eval.runs.config.MAX_STEP_TIMEOUT_S` is refused before any
  scene runs (it used to fail every scene's ``reset`` with ``OverflowError`` and exit 0);
- a garbage, truncated, damaged or symlinked ``results.sqlite`` is refused by ``score`` and
  ``verify``, naming the file (a symlinked one is never written through);
- an agent file with a syntax error is named with its line;
- ``scenarios show --png`` into a folder that cannot be written is refused before anything runs;
- click's refusals (an option's range, an unknown option, a missing one) are one line, not
  click's usage box;
- ``scenarios generate --num`` takes 1 to ``MAX_GENERATED_SCENES`` and never rewrites a suite's
  manifest on a refused value.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from metis_eval.cli.scenarios_cmd import MAX_GENERATED_SCENES
from metis_eval.runs.config import MAX_STEP_TIMEOUT_S, ScoreConfig
from tests.reliability.test_cli_errors import (  # read_only_dir is a fixture
    QUICK,
    assert_one_error_line,
    cli,
    read_only_dir,  # noqa: F401
)

SCENE = "mini-00003-cut_in"


def metis_eval(*args: str | Path) -> subprocess.CompletedProcess:
    """The real command, in a process of its own (``python -m metis_eval``)."""
    command = [sys.executable, "-m", "metis_eval", *map(str, args)]
    return subprocess.run(command, capture_output=True, text=True, timeout=180, env=os.environ)


def assert_one_error_line_of(proc: subprocess.CompletedProcess, code: int, *needles: str) -> str:
    """:func:`assert_one_error_line` for a real process."""
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout and "Usage:" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def assert_no_usage_box(result) -> None:
    assert "Usage:" not in result.output and "Try '" not in result.output, result.output


# ---- 4: step timeouts are finite, positive and at most a day ---------------------------


def _listing(directory: Path) -> list[str]:
    return sorted(str(p.relative_to(directory)) for p in directory.rglob("*")) if directory.exists() else []


@pytest.fixture(scope="module")
def refused_run(tmp_path_factory) -> list[str]:
    """What a run refused for its config (an unknown mode) leaves in its run directory."""
    out = tmp_path_factory.mktemp("refused") / "run"
    result = cli("score", "--agent", "constant_velocity", "--mode", "sideways", "--no-record", "--out", out)
    assert_one_error_line(result, 2, "mode")
    return _listing(out)


@pytest.mark.parametrize("seconds", ["1e300", "86401"])
def test_a_step_timeout_over_a_day_is_refused_before_any_scene(tmp_path, refused_run, seconds):
    out = tmp_path / "run"
    result = cli("score", "--agent", "constant_velocity", *QUICK, "--step-timeout", seconds, "--out", out)
    assert_one_error_line(result, 2, "step_timeout", f"at most {MAX_STEP_TIMEOUT_S:g}", f"found {float(seconds)}")
    assert _listing(out) == refused_run  # no results store, no summary: nothing beyond a refused run's
    assert not (out / "results.sqlite").exists()


def test_the_real_command_refuses_a_huge_step_timeout(tmp_path, refused_run):
    out = tmp_path / "run"
    proc = metis_eval("score", "--agent", "constant_velocity", *QUICK, "--step-timeout", "1e300", "--out", out)
    assert_one_error_line_of(proc, 2, "step_timeout", "at most 86400")
    assert proc.stdout == "" and _listing(out) == refused_run


@pytest.mark.parametrize("suite", ["mini", "citywalk-mini"])
def test_the_maximum_is_one_day_and_binds_driving_and_walking_runs(suite):
    assert MAX_STEP_TIMEOUT_S == 86400.0
    assert ScoreConfig(agent="constant_velocity", suite=suite, step_timeout=MAX_STEP_TIMEOUT_S).step_timeout == 86400
    with pytest.raises(ValueError, match=r"step_timeout: expected finite seconds > 0 and at most 86400"):
        ScoreConfig(agent="constant_velocity", suite=suite, step_timeout=1e300)


def _board(tmp_path: Path, extra: str = "") -> Path:
    config = tmp_path / "board.toml"
    config.write_text(
        f"num_scenes = 1\nmodes = ['pseudo']\nrecord = false\n{extra}"
        "[[entries]]\nname = 'cv'\nagent = 'constant_velocity'\n"
    )
    return config


def test_the_leaderboard_takes_no_step_timeout_and_says_so_in_one_line(tmp_path):
    out = tmp_path / "out"
    result = cli("leaderboard", _board(tmp_path), "--out", out, "--step-timeout", "1e300")
    assert_one_error_line(result, 2, "No such option: --step-timeout", "metis-eval leaderboard --help")
    assert_no_usage_box(result)
    result = cli("leaderboard", _board(tmp_path, "step_timeout = 1e300\n"), "--out", out)
    assert_one_error_line(result, 2, "top level: unknown field 'step_timeout'")
    assert not out.exists()


# ---- 6a: a results.sqlite that cannot be used ------------------------------------------


@pytest.fixture(scope="module")
def scored_run(tmp_path_factory) -> Path:
    """A real run directory of two scored scenes."""
    out = tmp_path_factory.mktemp("scored") / "run"
    result = cli(
        "score", "--agent", "constant_velocity", "--num-scenes", "2", "--mode", "pseudo", "--no-record", "--out", out
    )
    assert result.exit_code == 0, result.output
    return out


def _damage_a_page(path: Path) -> None:
    """Overwrite the scenes table's first page: the file opens, its rows cannot be read."""
    with sqlite3.connect(path) as db:
        page = db.execute("SELECT rootpage FROM sqlite_master WHERE name = 'scenes'").fetchone()[0]
        size = db.execute("PRAGMA page_size").fetchone()[0]
    db.close()
    with path.open("r+b") as file:
        file.seek((page - 1) * size)
        file.write(b"\xa5" * size)


def _broken_store(kind: str, scored_run: Path, run_dir: Path) -> tuple[Path, str]:
    """A run directory whose results.sqlite is broken as ``kind`` says; the store and a needle."""
    shutil.copytree(scored_run, run_dir)
    store = run_dir / "results.sqlite"
    if kind == "garbage":
        store.write_bytes(b"these are not the rows you are looking for\n" * 100)
    elif kind == "truncated":
        with store.open("r+b") as file:
            file.truncate(store.stat().st_size // 2)
    elif kind == "damaged page":
        _damage_a_page(store)
    else:
        store.unlink()
        store.symlink_to(scored_run / "results.sqlite")
        return store, f"found a symbolic link to {scored_run / 'results.sqlite'}"
    return store, "found a damaged file or one that is not SQLite"


KINDS = ["garbage", "truncated", "damaged page", "symlink"]


@pytest.mark.parametrize("kind", KINDS)
def test_verify_refuses_a_broken_results_store_in_one_line(scored_run, tmp_path, kind):
    before = (scored_run / "results.sqlite").read_bytes()
    store, needle = _broken_store(kind, scored_run, tmp_path / "run")
    assert_one_error_line(cli("verify", store.parent), 2, f"{store}: expected the run's results database", needle)
    assert (scored_run / "results.sqlite").read_bytes() == before  # a link's target is never opened


@pytest.mark.parametrize("kind", KINDS)
def test_score_refuses_a_broken_results_store_in_one_line(scored_run, tmp_path, kind):
    before = (scored_run / "results.sqlite").read_bytes()
    store, needle = _broken_store(kind, scored_run, tmp_path / "run")
    broken = store.read_bytes()
    result = cli("score", "--agent", "constant_velocity", *QUICK, "--out", store.parent)
    assert_one_error_line(result, 2, f"{store}: expected the run's results database", needle)
    assert (scored_run / "results.sqlite").read_bytes() == before  # never written through the link
    if kind != "damaged page":  # one that opens takes the run's config before its rows are read
        assert store.read_bytes() == broken  # left as it was found, for whoever looks into it


def test_the_real_verify_refuses_a_garbage_store_in_one_line(scored_run, tmp_path):
    store, needle = _broken_store("garbage", scored_run, tmp_path / "run")
    assert_one_error_line_of(metis_eval("verify", store.parent), 2, str(store), needle, "file is not a database")


# ---- 6b: an agent file with a syntax error ---------------------------------------------

BROKEN = (
    "from agents.constant_velocity import ConstantVelocityAgent\n\n\nclass Broken(ConstantVelocityAgent:\n    pass\n"
)
IMPORTS_BROKEN = """
import importlib.util
from pathlib import Path

spec = importlib.util.spec_from_file_location("helper", Path(__file__).with_name("helper.py"))
spec.loader.exec_module(importlib.util.module_from_spec(spec))
"""


@pytest.fixture
def broken_agent(tmp_path) -> Path:
    path = tmp_path / "broken_agent.py"
    path.write_text(BROKEN)
    return path


@pytest.mark.parametrize(
    "command",
    [
        ("score", "--agent", "{agent}", *QUICK),  # built before the run
        ("score", "--agent", "{agent}", "-o", "steps=1", *QUICK),  # its options are read first
        ("agents", "show", "{agent}"),
    ],
    ids=["score", "score-with-options", "agents-show"],
)
def test_an_agent_file_with_a_syntax_error_is_named_with_its_line(broken_agent, tmp_path, command):
    args = [a.format(agent=f"{broken_agent}:Broken") for a in command]
    result = cli(*args, *(["--out", tmp_path / "run"] if args[0] == "score" else []))
    assert_one_error_line(result, 2, f"agent file {broken_agent}, line 4", "syntax error: invalid syntax")
    assert not (tmp_path / "run" / "results.sqlite").exists()  # refused before any scene


def test_a_leaderboard_entry_with_a_syntax_error_is_named_with_its_line(broken_agent, tmp_path):
    config = tmp_path / "board.toml"
    config.write_text(f"num_scenes = 1\nmodes = ['pseudo']\n[[entries]]\nname = 'b'\nagent = '{broken_agent}:Broken'\n")
    result = cli("leaderboard", config, "--out", tmp_path / "out")
    assert_one_error_line(result, 2, "entries[0]", f"agent file {broken_agent}, line 4", "syntax error")


def test_a_syntax_error_in_a_file_the_agent_file_imports_names_that_file(tmp_path):
    (tmp_path / "helper.py").write_text("def oops(:\n")
    agent = tmp_path / "agent.py"
    agent.write_text(IMPORTS_BROKEN)
    result = cli("score", "--agent", f"{agent}:Agent", *QUICK, "--out", tmp_path / "run")
    line = assert_one_error_line(result, 2, f"agent file {tmp_path / 'helper.py'}, line 1", "syntax error")
    assert f"imported by the agent file {agent}" in line


def test_the_real_command_names_the_broken_agent_file(broken_agent, tmp_path):
    proc = metis_eval("score", "--agent", f"{broken_agent}:Broken", *QUICK, "--out", tmp_path / "run")
    assert_one_error_line_of(proc, 2, f"agent file {broken_agent}, line 4", "syntax error")


# ---- 6c: scenarios show --png into a folder that cannot be written ---------------------


def test_show_png_into_a_read_only_folder(read_only_dir):  # noqa: F811
    target = read_only_dir / "scene.png"
    result = cli("scenarios", "show", SCENE, "--png", target)
    assert_one_error_line(result, 2, f"--png {target}", f"{read_only_dir} cannot be written")
    assert result.stdout == ""  # refused before the scene was read or its summary printed


def test_show_png_with_an_extension_matplotlib_cannot_write(tmp_path):
    target = tmp_path / "scene.txt"
    assert_one_error_line(cli("scenarios", "show", SCENE, "--png", target), 2, f"--png {target}", "'txt'")
    assert not target.exists()


# ---- 6d: click's refusals are one line too ---------------------------------------------


REFUSED_OPTIONS = [
    (("score", "--agent", "constant_velocity", "--workers", "0"), ("'--workers'", "0 is not in the range x>=1")),
    (("score", "--agent", "constant_velocity", "--num-scenes", "-1"), ("'--num-scenes'", "-1 is not in the range")),
    (("score", "--agent", "constant_velocity", "--batch-size", "x"), ("'--batch-size'", "'x' is not a valid")),
    (("scenarios", "generate", "--suite", "mini", "--workers", "0"), ("'--workers'", "scenarios generate --help")),
    (("scenarios", "cache", "--suite", "mini", "--workers", "-3"), ("'--workers'", "-3 is not in the range")),
    (("score", "--workers", "2"), ("Missing option '--agent'", "see 'metis-eval score --help'")),
    (("score", "--agent", "constant_velocity", "--bogus"), ("No such option: --bogus",)),
    (("verify",), ("Missing argument 'run_dir'", "metis-eval verify --help")),
    (("--bogus",), ("No such option: --bogus", "see 'metis-eval --help'")),
    (("leaderbord",), ("No such command 'leaderbord'", "Did you mean 'leaderboard'?")),
]


@pytest.mark.parametrize(("args", "needles"), REFUSED_OPTIONS, ids=[" ".join(args) for args, _ in REFUSED_OPTIONS])
def test_a_refused_option_is_one_line_not_a_usage_box(tmp_path, args, needles):
    result = cli(*args)
    assert_one_error_line(result, 2, *needles)
    assert_no_usage_box(result)


def test_the_real_command_prints_a_range_error_in_one_line(tmp_path):
    proc = metis_eval("score", "--agent", "constant_velocity", "--workers", "0", "--out", tmp_path / "run")
    assert_one_error_line_of(proc, 2, "Invalid value for '--workers': 0 is not in the range x>=1")
    assert not (tmp_path / "run").exists()


def test_a_refused_option_under_format_json_is_one_json_document_and_is_forgotten(tmp_path):
    result = cli("score", "--format", "json", "--agent", "constant_velocity", "--workers", "0")
    assert_one_error_line(result, 2, "'--workers'")
    assert "'--workers'" in json.loads(result.stdout)["error"]
    # the next command in this process (one without --format) prints no JSON of the last one's
    result = cli("leaderboard", tmp_path / "missing.toml")
    assert_one_error_line(result, 2, "no such file")
    assert result.stdout == ""


def test_no_arguments_still_print_the_help():
    result = cli()
    assert "Commands:" in result.output and "error:" not in result.output


# ---- 7: scenarios generate --num -------------------------------------------------------


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> Path:
    """A real generated suite of one scene; its root."""
    root = tmp_path_factory.mktemp("generated")
    result = cli("scenarios", "generate", "--suite", "mini", "--num", "1", "--out", root)
    assert result.exit_code == 0, result.output
    return root


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("num", ["-5", "0", "99999999999999", str(MAX_GENERATED_SCENES + 1), "ten"])
def test_generate_refuses_a_scene_count_out_of_range_and_keeps_the_manifest(generated, num):
    before = _files(generated)
    assert "mini/manifest.json" in before
    result = cli("scenarios", "generate", "--suite", "mini", "--num", num, "--out", generated)
    assert_one_error_line(result, 2, "Invalid value for '--num'", repr(num) if num == "ten" else f"{num} is not in")
    if num != "ten":
        assert f"the range 1<=x<={MAX_GENERATED_SCENES}" in result.stderr
    assert _files(generated) == before  # the manifest and the scenes, byte for byte


def test_the_real_command_refuses_a_negative_scene_count(generated):
    before = _files(generated)
    proc = metis_eval("scenarios", "generate", "--suite", "mini", "--num", "-5", "--out", generated)
    assert_one_error_line_of(proc, 2, "'--num'", "-5 is not in the range 1<=x<=100000")
    assert _files(generated) == before


def test_the_maximum_number_of_scenes_fits_the_seed_layout_and_the_ids():
    from scenarios.suites import suite_spec

    spec = suite_spec("mini")
    last = MAX_GENERATED_SCENES - 1
    assert spec.scene_seed(last, 99) < (spec.seed + 1) * 10_000_000  # below the next base seed's range
    assert spec.scene_id(last).split("-")[1] == "99999"  # five digits: ids sort in scene order


def test_the_cli_and_the_library_share_one_maximum_and_the_library_refuses_too(tmp_path):
    from scenarios.suites import MAX_SCENES, generate_suite

    assert MAX_GENERATED_SCENES == MAX_SCENES
    for num in (0, -5, MAX_SCENES + 1, 2.5):
        with pytest.raises(ValueError, match=r"num_scenes: expected an integer from 1 to 100000"):
            generate_suite("mini", num_scenes=num, out=tmp_path)
    assert not any(tmp_path.iterdir())  # refused before anything was written


@pytest.mark.parametrize("seconds", [1e300, 86401.0, 0.0, -1.0, float("nan"), float("inf")])
def test_the_rollout_and_walk_options_of_the_library_refuse_the_same_timeouts(seconds):
    from metis_eval.rollout import RolloutOptions
    from metis_eval.walking.rollout import WalkOptions

    for options in (RolloutOptions, WalkOptions):
        with pytest.raises(ValueError, match=rf"{options.__name__}\.step_timeout: expected finite seconds > 0"):
            options(step_timeout=seconds)
    assert RolloutOptions(step_timeout=86400.0).step_timeout == 86400.0  # one day itself is allowed
    assert WalkOptions(step_timeout=None).step_timeout is None  # no limit: a run in this process
