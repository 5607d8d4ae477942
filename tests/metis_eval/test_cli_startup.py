"""The CLI answers at once: what ``--help``, ``scenarios list`` and ``agents list`` import.

- ``metis-eval --help`` imports none of torch, highway-env, scipy, Ray, gymnasium or numpy (the
  package registers its gymnasium environments only once gymnasium is imported, and reads its
  version only when asked);
- ``scenarios list`` imports none of them either, and ``agents list`` none but numpy's absence
  is not required of it: it reads every agent's options from its source, never importing torch;
- the environments are registered whichever of ``metis_eval`` and ``gymnasium`` comes first;
- an agent's options read from its source are exactly those read from the imported class, and a
  source that does not settle them is left to the import.

Timings are in ``docs/benchmarks.md`` (``benchmarks/bench_cli.py``), never asserted here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import typer.main as typer_main

from agents.registry import AGENTS, agent_names, describe, describe_agent, describe_source
from agents.source_signature import read_factory

HEAVY = ("torch", "highway_env", "scipy", "ray", "gymnasium", "numpy")
NOT_FOR_AGENTS = ("torch", "highway_env", "scipy", "ray", "gymnasium")
RUNS = (  # (agent, suite, mode, traffic): a walk, a drive that needs no heavy module, then one more each
    ("straight_to_target", "citywalk-mini", "closed-loop", None),
    ("constant_velocity", "mini", "pseudo", "log"),
    ("constant_velocity", "mini", "closed-loop", "log"),
    ("constant_velocity", "mini", "pseudo", "navsim-idm"),
)

# Runs the CLI in a fresh interpreter and prints which of the given modules it imported.
RUN_AND_LIST = """
import json, sys
sys.argv = ["metis-eval", *{args!r}]
from metis_eval.cli import main
try:
    main()
except SystemExit as exit:
    assert exit.code in (0, None), exit.code
print(json.dumps(sorted(m for m in {modules!r} if m in sys.modules)))
"""


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, env=os.environ)


def _imported_by(args: tuple[str, ...], modules: tuple[str, ...]) -> list[str]:
    proc = _python(RUN_AND_LIST.format(args=list(args), modules=modules))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_help_imports_nothing_heavy():
    command = [sys.executable, "-X", "importtime", "-m", "metis_eval", "--help"]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=180, env=os.environ)
    assert proc.returncode == 0 and "scenarios" in proc.stdout, proc.stderr[-3000:]
    imported = {line.rsplit("|", 1)[-1].strip() for line in proc.stderr.splitlines() if line.startswith("import time:")}
    assert sorted({m.split(".")[0] for m in imported} & set(HEAVY)) == []
    # nor any command's module, nor rich: the command list comes from metis_eval.cli.lazy.COMMANDS
    assert sorted(m for m in imported if m.startswith("metis_eval.cli.") and m.endswith("_cmd")) == []
    assert "rich" not in {m.split(".")[0] for m in imported}


def test_the_lazy_command_table_says_what_each_command_says():
    from typer import Context

    from metis_eval.cli.lazy import COMMANDS, load_command
    from metis_eval.cli.main import app

    group = typer_main.get_command(app)
    for name, entry in COMMANDS.items():
        command = load_command(name)
        assert entry.short_help == command.get_short_help_str(limit=10_000), name
        assert group.get_command(Context(group), name).name == name
    assert group.list_commands(Context(group)) == [*COMMANDS, "version"]


def test_an_unknown_command_suggests_a_lazy_one():
    from typer.testing import CliRunner

    from metis_eval.cli.main import app

    result = CliRunner().invoke(app, ["leaderbord"])
    assert result.exit_code == 2 and "Did you mean 'leaderboard'?" in result.output


@pytest.mark.parametrize("args", [("scenarios", "list"), ("scenarios", "list", "--suite", "mini", "--format", "json")])
def test_scenarios_list_imports_nothing_heavy(args):
    assert _imported_by(args, HEAVY) == []


@pytest.mark.parametrize("args", [("agents", "list"), ("agents", "show", "metis", "--format", "json")])
def test_agents_list_reads_the_agents_without_torch(args):
    assert _imported_by(args, NOT_FOR_AGENTS) == []


@pytest.mark.parametrize(
    "first, then",
    [("import metis_eval", "import gymnasium as gym"), ("import gymnasium as gym", "import metis_eval")],
)
def test_the_environments_are_registered_in_either_import_order(first, then):
    code = textwrap.dedent(f"""
        import sys
        {first}
        {then}
        print(sorted(i for i in gym.registry if i.startswith("metis_eval/")), metis_eval.__version__ != "")
    """)
    proc = _python(code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split() == ["['metis_eval/CityWalk-v0',", "'metis_eval/LogReplay-v0']", "True"]


def test_the_package_alone_imports_neither_gymnasium_nor_numpy():
    proc = _python("import sys, metis_eval; print(sorted(m for m in ('gymnasium', 'numpy') if m in sys.modules))")
    assert proc.returncode == 0 and proc.stdout.strip() == "[]", proc.stderr[-3000:]


def test_every_built_in_agent_reads_the_same_from_its_source_as_imported():
    for name in agent_names():
        target = AGENTS._factories[name]
        if isinstance(target, str):
            module, _, attribute = target.partition(":")
            source = read_factory(module, attribute)
            assert source is not None, f"{name}: its source no longer settles its options"
            assert describe_source(source, name) == describe(AGENTS.factory(name), name), name
        assert describe_agent(name) == describe(AGENTS.factory(name), name), name


PLAIN = '''
import os
from pathlib import Path

SPEED = 1.5


class Base:
    """A base."""

    task = "walk"

    def __init__(self, speed: float = SPEED, *, root: str | os.PathLike | None = None, **extra) -> None:
        """Build it.

        Args:
            speed: How fast.
            root: Where.
        """


class Plain(Base):
    """A plain agent: the summary line."""


class Own(Base):
    """Its own constructor."""

    def __init__(self, steps: int = 3, path: Path | None = None, flag: bool = False) -> None:
        pass


def factory(count: int = -2, names: tuple = ("a", "b")):
    """A function that builds an agent.

    Args:
        count: How many.
    """
'''

UNSETTLED = """
import dataclasses
import typing

from other_package import Something

LIMIT = len("abc")


def decorate(cls):
    return cls


@decorate
class Decorated:
    def __init__(self, x: int = 1) -> None:
        pass


@dataclasses.dataclass
class Data:
    x: int = 1


class Computed:
    def __init__(self, x: int = LIMIT) -> None:
        pass


class Foreign:
    def __init__(self, x: Something = None) -> None:
        pass


class FromThirdParty(Something):
    pass


class Proto(typing.Protocol):
    pass


class WithNew:
    def __new__(cls, x: int = 1):
        return super().__new__(cls)


class Meta(metaclass=type):
    pass


class Quoted:
    def __init__(self, x: "int" = 1) -> None:
        pass
"""


@pytest.fixture
def sources(tmp_path, monkeypatch):
    package = tmp_path / "fake_agents"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "plain.py").write_text(PLAIN)
    (package / "unsettled.py").write_text(UNSETTLED)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "fake_agents"
    for name in [m for m in sys.modules if m.startswith("fake_agents")]:
        del sys.modules[name]


@pytest.mark.parametrize("attribute", ["Base", "Plain", "Own", "factory"])
def test_a_plain_source_reads_as_its_imported_class(sources, attribute):
    source = read_factory(f"{sources}.plain", attribute)
    assert source is not None
    from_source = describe_source(source, attribute)
    module = __import__(f"{sources}.plain", fromlist=[attribute])
    assert from_source == describe(getattr(module, attribute), attribute)


def test_inherited_options_help_and_task_come_from_the_base(sources):
    info = describe_source(read_factory(f"{sources}.plain", "Plain"), "plain")
    assert [(o.name, o.type, o.default, o.help) for o in info.options] == [
        ("speed", "float", 1.5, "How fast."),
        ("root", "path | none", None, "Where."),
    ]
    assert info.open and info.task == "walk" and info.summary == "A plain agent: the summary line."


@pytest.mark.parametrize(
    "attribute",
    ["Decorated", "Data", "Computed", "Foreign", "FromThirdParty", "Proto", "WithNew", "Meta", "Quoted", "Missing"],
)
def test_a_source_that_does_not_settle_the_options_is_left_to_the_import(sources, attribute):
    assert read_factory(f"{sources}.unsettled", attribute) is None


def test_a_module_that_cannot_be_found_is_left_to_the_import():
    assert read_factory("no_such_package.agent", "Agent") is None


def test_a_runs_driver_imports_neither_scipy_signal_nor_highway_env_and_its_workers_preload_what_they_use(tmp_path):
    """What a ``score`` or ``leaderboard`` driver imports, and what the fork server imports for its workers.

    highway-env (reactive traffic) is imported where it is used, never by the driver; scipy.signal
    by no run at all (comfort's filter is :mod:`scenarios.savgol`'s matrix, 0.5-1 s of CPU
    less for every fork server). The fork server preloads what a run's workers import beyond
    the driver (:func:`metis_eval.runs.pool.preload`), and nothing heavy they do not: each run
    below (lightest first, in one process, in-process so its imports are this process's) may
    import only what its preload names, and its preload only what the runs so far imported.
    """
    code = textwrap.dedent(
        f"""
        import json, sys
        import metis_eval.cli.score_cmd, metis_eval.runs.execute, metis_eval.leaderboard.run, metis_eval.report
        driver = sorted(m for m in ("scipy.signal", "highway_env", "torch") if m in sys.modules)
        from metis_eval.runs import Execution, ScoreConfig, run
        from metis_eval.runs.pool import preload
        NEEDS = {{  # a module a run imported -> what its preload must name for it
            "highway_env": "scenarios.reactive",
            "scenarios.navsim_idm": "scenarios.navsim_idm",
        }}
        runs = []
        for i, (agent, suite, mode, traffic) in enumerate({RUNS!r}):
            config = ScoreConfig(agent=agent, suite=suite, mode=mode, traffic=traffic, num_scenes=1, record=False)
            before = set(sys.modules)
            run(config, Execution(isolate=False), {str(tmp_path)!r} + f"/{{i}}")
            used = sorted(NEEDS[m] for m in NEEDS if m in sys.modules and m not in before)
            so_far = sorted(NEEDS[m] for m in NEEDS if m in sys.modules)
            runs.append([suite, mode, traffic, used, so_far, preload([config])])
        print(json.dumps([driver, runs, "scipy.signal" in sys.modules]))
        """
    )
    proc = _python(code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    driver, runs, signal_imported = json.loads(proc.stdout.strip().splitlines()[-1])
    assert driver == [] and not signal_imported
    for suite, mode, traffic, used, so_far, preloaded in runs:
        heavy = [m for m in preloaded if m in ("scenarios.reactive", "scenarios.navsim_idm")]
        assert set(used) <= set(preloaded), (suite, mode, traffic, used, preloaded)
        assert set(heavy) <= set(so_far), (suite, mode, traffic, heavy, so_far)
    assert [r[3] for r in runs] == [[], [], ["scenarios.reactive"], ["scenarios.navsim_idm"]]


def test_a_runs_fork_server_preloads_a_builtin_agents_module_and_no_other():
    """Metis's workers fork with torch imported once per run; an agent file is imported only by its worker."""
    from metis_eval.runs import ScoreConfig
    from metis_eval.runs.pool import preload

    faulty = str(Path(__file__).parents[1] / "fixtures" / "hostile_agents.py") + ":Loud"
    assert "agents.metis.agent" in preload([ScoreConfig(agent="metis", suite="mini")])
    assert "agents.metis.walker" in preload([ScoreConfig(agent="metis_walk", suite="citywalk-mini")])
    assert not [m for m in preload([ScoreConfig(agent=faulty, suite="mini")]) if m.startswith("agents")]
