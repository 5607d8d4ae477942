"""The CLI's rough edges (issue 15, item 3): agent options, ``agents list/show``, errors, start-up.

- ``-o KEY=VALUE`` is typed by the agent's constructor: an unknown key names the agent's options
  and the closest one, a bad value names the option and its type, booleans are only
  true/false/yes/no/1/0, and ``-o a=1,b=2`` is two options;
- ``agents list`` and ``agents show NAME`` print every option's type, default and help;
- a failure is one ``error:`` line (no quotes around it, no tuple reprs), and with
  ``--format json`` also one JSON object on stdout;
- ``--help`` and ``scenarios list`` import none of the heavy modules (timings are in
  ``docs/benchmarks.md``, never asserted here);
- a truncated recording's error says that ``--tolerant`` recovers it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app
from scenarios.suites import load_suite

HEAVY = ("torch", "highway_env", "scipy", "matplotlib", "shapely", "ray")
QUICK = ("--num-scenes", "1", "--mode", "pseudo", "--no-record")

# An agent whose constructor reports the values it was given: the build fails with them in its
# one error line, so a test sees what `-o` made of its text without running a scene.
REPORTING_AGENT = '''
from agents.constant_velocity import ConstantVelocityAgent


class Reports(ConstantVelocityAgent):
    """Reports its options.

    Args:
        flag: A boolean option.
        other: Another one.
        name: Some text.
    """

    def __init__(self, flag: bool = False, other: bool = False, name: str = "") -> None:
        raise ValueError(f"built with flag={flag!r} other={other!r} name={name!r}")
'''


@pytest.fixture(scope="module")
def reporting_agent(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("agents") / "reporting_agent.py"
    path.write_text(REPORTING_AGENT)
    return f"{path}:Reports"


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def error_line(result, code: int = 2) -> str:
    """The one ``error:`` line on stderr (exit ``code``, no traceback)."""
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert not lines[0].startswith(("error: '", 'error: "')), lines[0]  # no quotes around the message
    return lines[0]


# ---- -o KEY=VALUE -----------------------------------------------------------------------


def test_an_unknown_option_lists_the_agents_options_and_the_closest(tmp_path):
    line = error_line(cli("score", "--agent", "metis", "-o", "stepz=2", *QUICK, "--out", tmp_path / "run"))
    assert "--agent-option stepz=2" in line and "takes no option 'stepz'" in line
    assert "did you mean steps?" in line
    for option in ("checkpoint", "num_samples", "selection", "with_video", "show_future", "micro_batch"):
        assert option in line, (option, line)
    assert not (tmp_path / "run").exists()


def test_a_bad_value_names_the_option_and_its_type(tmp_path):
    line = error_line(cli("score", "--agent", "metis", "-o", "steps=abc", *QUICK, "--out", tmp_path / "run"))
    assert "--agent-option steps=abc" in line and "'steps'" in line and "int" in line, line
    assert "invalid literal" not in line


def test_booleans_are_only_true_false_yes_no_1_0(reporting_agent, tmp_path):
    line = error_line(cli("score", "--agent", reporting_agent, "-o", "flag=maybe", *QUICK, "--out", tmp_path))
    assert "'flag'" in line and "true/false/yes/no/1/0" in line and "maybe" in line, line
    for text, value in (("yes", True), ("no", False), ("1", True), ("0", False), ("TRUE", True), ("false", False)):
        line = error_line(cli("score", "--agent", reporting_agent, "-o", f"flag={text}", *QUICK, "--out", tmp_path))
        assert f"built with flag={value}" in line, (text, line)


def test_a_comma_followed_by_a_key_starts_another_option(reporting_agent, tmp_path):
    result = cli("score", "--agent", reporting_agent, "-o", "flag=true,other=yes", *QUICK, "--out", tmp_path)
    assert "built with flag=True other=True name=''" in error_line(result)
    result = cli("score", "--agent", reporting_agent, "-o", "name=a,b", *QUICK, "--out", tmp_path)
    assert "name='a,b'" in error_line(result)  # a comma without KEY= after it is part of the value
    result = cli("score", "--agent", "metis", "-o", "with_video=true,show_fture=true", *QUICK, "--out", tmp_path)
    assert "takes no option 'show_fture'; did you mean show_future?" in error_line(result)  # not dropped


# ---- agents list / show -----------------------------------------------------------------


def test_agents_show_prints_types_defaults_and_help():
    result = cli("agents", "show", "metis")
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0].startswith("metis: ") and lines[1].split() == ["option", "type", "default", "help"]
    rows = {line.split()[0]: line for line in lines[2:]}
    assert "int" in rows["steps"] and "5" in rows["steps"] and "Euler denoising steps" in rows["steps"]
    assert "bool" in rows["with_video"] and "false" in rows["with_video"]
    assert "path | none" in rows["checkpoint"]
    data = json.loads(cli("agents", "show", "metis", "--format", "json").stdout)
    steps = next(o for o in data["options"] if o["name"] == "steps")
    assert steps["type"] == "int" and steps["default"] == 5 and steps["help"].startswith("Euler denoising steps")


def test_agents_list_shows_every_agent_and_its_options(reporting_agent):
    result = cli("agents", "list")
    assert result.exit_code == 0, result.output
    for name in ("constant_velocity", "human", "pdm_closed", "metis", "num_samples", "micro_batch"):
        assert name in result.stdout, name
    data = json.loads(cli("agents", "list", "--format", "json").stdout)
    assert {a["name"] for a in data} >= {"constant_velocity", "human", "pdm_closed", "metis"}
    shown = json.loads(cli("agents", "show", reporting_agent, "--format", "json").stdout)
    assert [(o["name"], o["type"], o["help"]) for o in shown["options"]] == [
        ("flag", "bool", "A boolean option."),
        ("other", "bool", "Another one."),
        ("name", "str", "Some text."),
    ]


def test_agents_show_of_an_unknown_agent_suggests_one():
    assert "did you mean 'pdm_closed'?" in error_line(cli("agents", "show", "pdm_clsoed"))


# ---- errors: one line, and JSON under --format json --------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ("scenarios", "list", "--suite", "nope", "--format", "json"),
        ("agents", "show", "nope", "--format", "json"),
        ("score", "--agent", "constant_velocity", "-o", "unknown=1", *QUICK, "--format", "json"),
    ],
)
def test_a_failure_under_format_json_is_a_json_object_on_stdout(args):
    result = cli(*args)
    line = error_line(result)
    assert json.loads(result.stdout) == {"error": line.removeprefix("error: ")}


def test_choices_are_listed_in_words_not_as_tuples():
    line = error_line(cli("scenarios", "cache", "--suite", "mini", "--protocol", "three-stage"))
    assert "--protocol three-stage: expected one-stage or two-stage" in line and "(" not in line
    assert "expected table or json" in error_line(cli("scenarios", "list", "--format", "xml"))


# ---- start-up: the light commands import nothing heavy -------------------------------------

LIGHT = """
import sys
from typer.testing import CliRunner
from metis_eval.cli.main import app
for args in (["--help"], ["scenarios", "list"], ["scenarios", "list", "--suite", "mini", "--format", "json"]):
    assert CliRunner().invoke(app, args).exit_code == 0, args
print(sorted(m for m in {heavy!r} if m in sys.modules))
"""


def test_the_light_commands_import_no_heavy_module():
    code = LIGHT.format(heavy=HEAVY)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=os.environ)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]", proc.stdout


def test_the_real_help_imports_no_heavy_module():
    command = [sys.executable, "-X", "importtime", "-m", "metis_eval", "--help"]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=120, env=os.environ)
    assert proc.returncode == 0 and "scenarios" in proc.stdout, proc.stderr[-2000:]
    imported = {line.rsplit("|", 1)[-1].strip() for line in proc.stderr.splitlines() if line.startswith("import time:")}
    assert not {m for m in imported if m.split(".")[0] in HEAVY}


# ---- replay: a truncated recording points at --tolerant ------------------------------------


def test_a_truncated_file_points_at_tolerant(tmp_path):
    suite = load_suite("mini")
    data = Path(suite.path(suite.scene_ids[0])).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    line = error_line(cli("replay", cut))
    assert "truncated" in line and "--tolerant" in line, line
