"""A locally started Ray is private, and its actors import this project wherever a run starts.

Every check here runs the real Ray backend (``metis_eval.runs.run`` with ``backend="ray"``, no
``--address``) in a child process (this file, run as a script) inside a network namespace of its
own (``unshare -n``, as root; :mod:`tests.reliability.netns`). The namespace has loopback and a
veth pair whose two ends both stay inside it, with addresses (10.203.0.1/24, 10.203.0.2/24) and a
default route: Ray has a machine address it could bind to and an outside world it could try to
reach, yet even a Ray that is not private exposes nothing and reaches nobody. While the run goes
a monitor samples the namespace's socket table (psutil), and a ``sitecustomize`` audit hook,
inherited by every Python process of the run, records each ``connect``/``sendto``/``sendmsg`` and
name lookup toward a non-loopback address. The child reports its rows as JSON.

The run starts from a folder holding decoy ``agents/``, ``scenarios/``, ``metrics/`` and
``metis_eval/`` packages that raise on import: Ray puts the driver's working directory first on
its workers' ``sys.path``, which used to make every actor die on the decoy.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import pytest

# The child runs this file as a script, where `tests` is no package, and so does a worker process
# the child's run starts (multiprocessing imports the script again, as __mp_main__): neither needs it.
if __name__ not in ("__main__", "__mp_main__"):
    from tests.reliability import netns

pytestmark = pytest.mark.slow  # started first (tests/conftest.py)
CHILD_TIMEOUT_S = 420  # one Ray start (150 s once, under load on 2 cores) and three runs
DECOYS = ("agents", "scenarios", "metrics", "metis_eval")
BOOM_AGENTS = '''"""Agents that cannot start (test_ray_private): one raises, one ends its process."""
import os
import sys


class RaisingAgent:
    def __init__(self, **options):
        raise RuntimeError("boom agent refuses to start")


class ExitingAgent:
    def __init__(self, **options):
        print("boom agent exits hard, without a traceback", file=sys.stderr, flush=True)
        os._exit(3)
'''


# ---- the child: runs inside the namespace ---------------------------------------------------


def _score(agent_spec: str, num_scenes: int, run_dir: Path, prebuilt: bool) -> dict:
    from agents import make_agent
    from metis_eval.runs import Execution, ScoreConfig, run

    config = ScoreConfig(agent=agent_spec, suite="mini", num_scenes=num_scenes, record=False)
    # The dying agents cannot start in the driver either: give it a working one, the actors build the spec.
    agent = make_agent("constant_velocity") if prebuilt else None
    start = time.perf_counter()
    result = run(config, Execution(backend="ray", workers=1), run_dir=run_dir, agent=agent)
    rows = [{"scene_id": r.scene_id, "outcome": r.outcome, "error": r.error} for r in result.rows]
    return {"agent": agent_spec, "wall_s": round(time.perf_counter() - start, 1), "rows": rows}


def _child(out: Path) -> None:
    """Three runs on one private Ray, reported to ``out``: two scenes, then two agents that kill their actors.

    Ray is started once, as a run starts it (a run that finds Ray up uses it and leaves it
    running): a private Ray's start is most of the child's time on 2 cores.
    """
    import ray

    from metis_eval.runs.ray_backend import _init

    started = _init(None, 1)
    try:
        runs = {"decoy": _score("constant_velocity", 2, out.parent / "run-decoy", prebuilt=False)}
        for name in ("RaisingAgent", "ExitingAgent"):
            runs[name] = _score(f"boom_agent.py:{name}", 1, out.parent / f"run-{name}", prebuilt=True)
    finally:
        if started:
            ray.shutdown()
    out.write_text(json.dumps({"runs": runs}, indent=1))


# ---- the parent: pytest -----------------------------------------------------------------------


def _workspace(root: Path) -> Path:
    """The folder the run starts from: decoy project packages that raise on import, and the boom agents."""
    work = root / "work"
    for name in DECOYS:
        (work / name).mkdir(parents=True)
        (work / name / "__init__.py").write_text(f"raise ImportError('the decoy {name}/ of the run folder')\n")
    (work / "boom_agent.py").write_text(BOOM_AGENTS)
    return work


def _run_child(root: Path) -> dict:
    """This file's child, in a namespace of its own: its runs, the socket table, the audit lines."""
    pytest.importorskip("ray")
    netns.skip_unless_available("the Ray privacy check")
    work, out = _workspace(root), root / "report.json"
    # A plain script, not ``-m``: the driver's sys.path then holds this folder, not the decoys' one.
    child = netns.run([sys.executable, __file__, "--child", str(out)], root, cwd=work, timeout_s=CHILD_TIMEOUT_S)
    assert child["returncode"] == 0, f"the child failed:\n{child['stdout'][-3000:]}\n{child['stderr'][-6000:]}"
    return {**json.loads(out.read_text()), "sockets": child["sockets"], "audit": child["audit"]}


@pytest.fixture(scope="module")
def ray_child(tmp_path_factory) -> dict:
    return _run_child(tmp_path_factory.mktemp("ray-private"))


def test_a_local_ray_listens_and_connects_on_loopback_only(ray_child):
    sockets = ray_child["sockets"]
    listening = netns.listening(sockets)
    servers = {name for s in listening for name in s["processes"]}
    # The sampler must have seen Ray serve at all, or the checks below prove nothing.
    assert {"gcs_server", "raylet"} <= servers, netns.table(sockets)
    exposed = [s for s in listening if netns.outside(s["laddr"])]
    assert not exposed, f"listening beyond loopback:\n{netns.table(exposed)}"
    outside = [s for s in sockets if s["raddr"] and netns.outside(s["raddr"])]
    assert not outside, f"connections beyond loopback:\n{netns.table(outside)}"
    assert not ray_child["audit"], "\n".join(ray_child["audit"])


def test_actors_import_the_project_not_the_folder_the_run_starts_from(ray_child):
    rows = ray_child["runs"]["decoy"]["rows"]
    assert len(rows) == 2
    assert all(row["outcome"] == "scored" for row in rows), [(r["scene_id"], r["outcome"], r["error"]) for r in rows]


def test_a_dead_actor_row_names_the_cause(ray_child):
    raising, exiting = (ray_child["runs"][name]["rows"] for name in ("RaisingAgent", "ExitingAgent"))
    assert [r["outcome"] for r in raising + exiting] == ["sim_error", "sim_error"]
    # From the actor's error (the exception its __init__ raised) ...
    assert "RuntimeError: boom agent refuses to start" in raising[0]["error"], raising[0]["error"]
    # ... and, for a process that ended without a traceback, from its Ray worker log.
    assert "boom agent exits hard, without a traceback" in exiting[0]["error"], exiting[0]["error"]


if __name__ == "__main__" and sys.argv[1:2] == ["--child"]:
    _child(Path(sys.argv[2]))
