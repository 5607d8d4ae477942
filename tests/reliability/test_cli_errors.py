"""The CLI's failures are one line on stderr with a meaningful exit code, never a traceback.

Also: text from data (error messages, entry names) is printed as it is, never read as rich
markup, and a run in which every scene was the harness's own failure does not exit 0.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app
from metis_eval.leaderboard import LeaderboardConfigError, load_leaderboard

MARKUP_MESSAGE = "bad [/] plan [step 5]"  # a closing tag with nothing open, and text that looks like a tag

AGENTS = f"""
import os

from agents.constant_velocity import ConstantVelocityAgent


class Raises(ConstantVelocityAgent):
    name = "raises"

    def act(self, observation):
        if observation.time_s >= 1.0:  # after a few plans, so a recording has something to draw
            raise RuntimeError({MARKUP_MESSAGE!r})
        return super().act(observation)


class Exits(ConstantVelocityAgent):
    name = "exits"

    def act(self, observation):
        os._exit(3)  # every worker dies: every scene ends sim_error, the harness's failure
"""

QUICK = ("--num-scenes", "1", "--mode", "pseudo", "--no-record")


@pytest.fixture(scope="module")
def agents_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("agents") / "markup_agents.py"
    path.write_text(AGENTS)
    return path


def cli(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def assert_one_error_line(result, code: int, *needles: str) -> str:
    """Exit ``code``, exactly one line on stderr, naming every needle, and no traceback."""
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _writable(directory: Path) -> bool:
    probe = directory / "probe"
    try:
        probe.write_text("")
    except OSError:
        return False
    probe.unlink()
    return True


@pytest.fixture
def read_only_dir(tmp_path):
    """A directory this process really cannot write to, root included (an immutable one for root)."""
    target = tmp_path / "read-only"
    target.mkdir()
    target.chmod(0o555)
    immutable = False
    if _writable(target):  # root ignores modes; the immutable attribute binds root too
        chattr = shutil.which("chattr")
        immutable = chattr is not None and subprocess.run([chattr, "+i", str(target)]).returncode == 0
        if not immutable or _writable(target):
            pytest.skip("cannot make a directory that this user cannot write")
    yield target
    if immutable:
        subprocess.run([shutil.which("chattr"), "-i", str(target)], check=True)
    target.chmod(0o755)


@pytest.fixture(scope="module")
def recording(agents_file, tmp_path_factory) -> Path:
    """A real recording of one scene whose agent failed with a markup-like message."""
    out = tmp_path_factory.mktemp("recorded")
    result = cli("score", "--agent", f"{agents_file}:Raises", "--num-scenes", "1", "--out", out, "--format", "json")
    assert result.exit_code == 0, result.output
    (path,) = (out / "recordings").glob("*.mcap")
    return path


# ---- item 9: one line, exit 2 ---------------------------------------------------------


def test_an_option_the_agent_does_not_take(tmp_path):
    result = cli("score", "--agent", "constant_velocity", "-o", "unknown=1", *QUICK, "--out", tmp_path / "run")
    assert_one_error_line(result, 2, "--agent-option unknown=1", "constant_velocity", "takes no option 'unknown'")
    assert not (tmp_path / "run").exists()  # refused before anything ran


def test_a_malformed_agent_option(tmp_path):
    result = cli("score", "--agent", "constant_velocity", "-o", "steps", *QUICK, "--out", tmp_path / "run")
    assert_one_error_line(result, 2, "--agent-option steps", "expected KEY=VALUE")


def test_a_checkpoint_for_an_agent_that_takes_none(tmp_path):
    result = cli("score", "--agent", "constant_velocity", "--checkpoint", tmp_path, *QUICK, "--out", tmp_path / "run")
    assert_one_error_line(result, 2, f"--checkpoint {tmp_path}", "takes no checkpoint")


def test_a_leaderboard_entry_option_the_agent_does_not_take(tmp_path):
    config = tmp_path / "board.toml"
    config.write_text(
        "num_scenes = 1\nmodes = ['pseudo']\n[[entries]]\nname = 'cv'\nagent = 'constant_velocity'\n"
        "options = { unknown = 1 }\n"
    )
    result = cli("leaderboard", config, "--out", tmp_path / "out")
    assert_one_error_line(result, 2, f"{config}: entries[0].options.unknown = 1", "'cv'", "takes no option 'unknown'")


def test_the_real_command_prints_one_line_too(tmp_path):
    command = [str(Path(sys.executable).parent / "metis-eval"), "score", "--agent", "constant_velocity"]
    command += ["-o", "unknown=1", *QUICK, "--out", str(tmp_path / "run")]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=120, env=os.environ)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "--agent-option unknown=1" in proc.stderr


def test_out_is_a_file(tmp_path):
    target = tmp_path / "results.txt"
    target.write_text("not a directory")
    result = cli("score", "--agent", "constant_velocity", *QUICK, "--out", target)
    assert_one_error_line(result, 2, f"--out {target}", "expected a directory, found a file")


def test_out_under_a_file(tmp_path):
    blocker = tmp_path / "results.txt"
    blocker.write_text("not a directory")
    result = cli("score", "--agent", "constant_velocity", *QUICK, "--out", blocker / "run")
    assert_one_error_line(result, 2, f"--out {blocker / 'run'}", f"{blocker} is a file")


def test_out_read_only(read_only_dir):
    result = cli("score", "--agent", "constant_velocity", *QUICK, "--out", read_only_dir / "run")
    assert_one_error_line(result, 2, f"--out {read_only_dir / 'run'}", f"{read_only_dir} cannot be written")


def test_leaderboard_out_is_a_file(tmp_path):
    config = tmp_path / "board.toml"
    config.write_text("num_scenes = 1\nmodes = ['pseudo']\n[[entries]]\nname = 'cv'\nagent = 'constant_velocity'\n")
    target = tmp_path / "out.txt"
    target.write_text("")
    assert_one_error_line(cli("leaderboard", config, "--out", target), 2, f"--out {target}", "found a file")


def test_replay_of_a_directory(tmp_path):
    assert_one_error_line(cli("replay", tmp_path), 2, str(tmp_path), "found a directory")


def test_replay_render_into_a_read_only_folder(recording, read_only_dir):
    target = read_only_dir / "scene.gif"
    result = cli("replay", recording, "--render", target)
    assert_one_error_line(result, 2, f"--render {target}", f"{read_only_dir} cannot be written")


def test_replay_render_onto_a_directory(recording, tmp_path):
    assert_one_error_line(cli("replay", recording, "--render", tmp_path), 2, f"--render {tmp_path}", "directory")


# ---- item 5b: data is never markup ----------------------------------------------------


def test_an_error_message_that_looks_like_markup_is_printed_verbatim(agents_file, tmp_path):
    result = cli("score", "--agent", f"{agents_file}:Raises", "--num-scenes", "1", "--no-record", "--out", tmp_path)
    assert result.exit_code == 0, result.output
    assert f"RuntimeError: {MARKUP_MESSAGE}" in result.stdout


def test_replay_prints_the_recorded_error_verbatim(recording):
    result = cli("replay", recording)
    assert result.exit_code == 0, result.output
    assert MARKUP_MESSAGE in result.stdout


def test_a_leaderboard_entry_name_that_looks_like_markup(tmp_path):
    config = tmp_path / "board.toml"
    config.write_text(
        "num_scenes = 1\nmodes = ['pseudo']\nrecord = false\n"
        "[[entries]]\nname = 'CV [/] [step 5]'\nagent = 'constant_velocity'\n"
    )
    result = cli("leaderboard", config, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "done: CV [/] [step 5] / mini / pseudo" in result.stderr


# ---- item 7: entry folders must be distinct -------------------------------------------


@pytest.mark.parametrize(("first", "second", "folder"), [("A B", "A_B", "A_B"), ("Metis", "metis", "Metis")])
def test_entries_sharing_a_folder_are_refused(tmp_path, first, second, folder):
    config = tmp_path / "board.toml"
    config.write_text(
        f"out = '{tmp_path / 'out'}'\n"
        f"[[entries]]\nname = '{first}'\nagent = 'constant_velocity'\n"
        f"[[entries]]\nname = '{second}'\nagent = 'human'\n"
    )
    with pytest.raises(LeaderboardConfigError) as err:
        load_leaderboard(config)
    for needle in (str(config), repr(first), repr(second), str(tmp_path / "out" / folder)):
        assert needle in str(err.value)
    line = assert_one_error_line(cli("leaderboard", config), 2, repr(first), repr(second))
    assert not (tmp_path / "out").exists(), line  # refused before anything ran


# ---- the exit rule: a run that is all sim_error fails ---------------------------------


def test_a_run_in_which_every_scene_is_a_sim_error_exits_1(agents_file, tmp_path):
    result = cli("score", "--agent", f"{agents_file}:Exits", *QUICK, "--out", tmp_path, "--format", "json")
    assert result.exit_code == 1, result.output
    assert json.loads(result.stdout)["outcomes"]["sim_error"] == 1  # the outputs came first
    assert list(tmp_path.glob("summary-*.json")) and (tmp_path / "results.sqlite").exists()
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in result.output, result.stderr
    assert "sim_error" in errors[0] and "mini-00000-following: the worker process died" in errors[0], errors[0]


def test_a_leaderboard_entry_that_is_all_sim_error_exits_1(agents_file, tmp_path):
    config = tmp_path / "board.toml"
    config.write_text(
        "num_scenes = 1\nmodes = ['pseudo']\nrecord = false\n"
        f"[[entries]]\nname = 'dies'\nagent = '{agents_file}:Exits'\n"
        "[[entries]]\nname = 'cv'\nagent = 'constant_velocity'\n"
    )
    result = cli("leaderboard", config, "--out", tmp_path / "out")
    assert result.exit_code == 1, result.output
    assert (tmp_path / "out" / "leaderboard.md").exists()  # the reports were written first
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: dies / mini / pseudo: "), result.stderr
    assert "worker process died" in errors[0]
