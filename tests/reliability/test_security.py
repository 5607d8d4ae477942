"""Security: no unpickling anywhere, no network at run time, outputs stay inside the run directory."""

from __future__ import annotations

import re
import socket
from pathlib import Path

import pytest

from metis_eval.recording.recorder import recording_path, safe_name

PACKAGES = ("metis_eval", "agents", "scenarios", "metrics")
ROOT = Path(__file__).parents[2]


def _sources():
    for package in PACKAGES:
        yield from sorted((ROOT / package).rglob("*.py"))


def test_no_code_path_can_unpickle():
    # builtin eval/exec only: not `module.eval()` (torch's eval mode) or a method named eval
    forbidden = re.compile(
        r"\bpickle\.loads?\(|\btorch\.load\(|\bjoblib\.load\(|\bdill\.|yaml\.load\("
        r"|(?<![.\w])(?<!def )eval\(|(?<![.\w])exec\("
    )
    offenders = []
    for path in _sources():
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if forbidden.search(line) and "weights_only=True" not in line:
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, offenders


@pytest.mark.parametrize("scene_id", ["../../etc/passwd", "/abs/path", "..", "a/b\\c", "x" * 300, "\x00nul", ".hidden"])
def test_hostile_scene_ids_cannot_leave_the_run_directory(tmp_path, scene_id):
    path = recording_path(tmp_path, scene_id, "closed-loop").resolve()
    assert path.parent == tmp_path.resolve()
    assert len(path.name) < 200 and not path.name.startswith(".")
    assert "/" not in safe_name(scene_id) and "\\" not in safe_name(scene_id)


def test_nothing_reaches_for_the_network(monkeypatch, tmp_path):
    """A Metis rollout with recording, scoring and the checkpoint load, with sockets disabled."""

    def refuse(*args, **kwargs):
        raise AssertionError(f"network access attempted: {args!r}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(socket, "getaddrinfo", refuse)
    from agents import make_agent
    from metis_eval.recording import McapRecorder
    from metis_eval.rollout import RolloutOptions, run_scenes
    from scenarios.suites import load_suite

    scene = load_suite("mini").load("mini-00000-following")
    results = run_scenes(make_agent("metis", steps=1), [scene], RolloutOptions(mode="pseudo"), [McapRecorder(tmp_path)])
    assert results[0].scored


def test_ray_is_started_private_and_without_dashboard(monkeypatch):
    ray = pytest.importorskip("ray")
    from metis_eval.runs import ray_backend

    seen = {}
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **kwargs: seen.update(kwargs))
    assert ray_backend._init(None, 2) is True
    assert seen["include_dashboard"] is False and seen["dashboard_host"] == "127.0.0.1"
    assert seen["object_store_memory"] == ray_backend.OBJECT_STORE_BYTES and seen["num_cpus"] == 2


def test_text_encoders_load_only_from_local_paths(tmp_path):
    from agents.metis.checkpoint import CheckpointError
    from agents.metis.text import T5TextEncoder

    with pytest.raises((CheckpointError, FileNotFoundError, ValueError), match="local"):
        T5TextEncoder(tmp_path / "not-here", 16)
