"""GPU placement of scoring workers, checked on a CPU-only machine.

The local backend gives worker k the k-th visible GPU; a real two-worker pool run with a fake
``CUDA_VISIBLE_DEVICES=0,1`` shows each worker process sees exactly one, a different one. Ray's
part is only plumbing here: on a machine without GPUs Ray would never schedule an actor that
requests ``num_gpus`` > 0, so the test checks the options the actors are built with.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from metis_eval.runs import Execution, ScoreConfig, run
from metis_eval.runs.pool import assign_gpus, placement, visible_gpus, wants_gpu
from metis_eval.runs.ray_backend import actor_options

AGENT = str(Path(__file__).parents[1] / "fixtures" / "gpu_agents.py") + ":ReportsGpu"


@pytest.mark.parametrize(
    ("num_workers", "visible", "expected"),
    [
        (2, ["0", "1"], ["0", "1"]),
        (5, ["0", "1"], ["0", "1", "0", "1", "0"]),
        (1, ["3", "5", "7"], ["3"]),
        (3, ["GPU-aa", "GPU-bb"], ["GPU-aa", "GPU-bb", "GPU-aa"]),
        (3, [], [None, None, None]),
        (0, ["0"], []),
    ],
)
def test_assign_gpus_is_round_robin(num_workers, visible, expected):
    assert assign_gpus(num_workers, visible) == expected


@pytest.mark.parametrize(
    ("value", "expected"),
    [("0,1", ["0", "1"]), (" 2, 3 ", ["2", "3"]), ("", []), ("-1", []), ("0,-1,1", ["0"]), ("GPU-x", ["GPU-x"])],
)
def test_visible_gpus_reads_cuda_visible_devices(value, expected):
    assert visible_gpus({"CUDA_VISIBLE_DEVICES": value}) == expected


def test_visible_gpus_falls_back_to_nvidia_smi(tmp_path, monkeypatch):
    tool = tmp_path / "nvidia-smi"
    tool.write_text("#!/bin/sh\necho 'GPU 0: NVIDIA H100 (UUID: GPU-a)'\necho 'GPU 1: NVIDIA H100 (UUID: GPU-b)'\n")
    tool.chmod(tool.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("PATH", f"{tmp_path}{os.pathsep}{os.environ['PATH']}")
    assert visible_gpus({}) == ["0", "1"]
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))  # no nvidia-smi at all: no GPU
    assert visible_gpus({}) == []


def test_only_agents_asking_for_a_gpu_are_placed(monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")
    cuda = ScoreConfig(agent=AGENT)  # the fixture's default device is cuda
    assert wants_gpu(cuda)
    assert wants_gpu(ScoreConfig(agent=AGENT, agent_options=(("device", "auto"),)))
    assert not wants_gpu(ScoreConfig(agent=AGENT, agent_options=(("device", "cuda:1"),)))  # picked by hand
    assert not wants_gpu(ScoreConfig(agent=AGENT, agent_options=(("device", "cpu"),)))
    assert not wants_gpu(ScoreConfig(agent="constant_velocity"))  # no device option at all
    assert wants_gpu(ScoreConfig(agent="metis"))  # Metis's default device is auto
    assert placement(cuda, 3) == ["0", "1", "0"]
    assert placement(ScoreConfig(agent="constant_velocity"), 2) == [None, None]


def _seen(report_dir: Path) -> dict[int, str]:
    """pid -> CUDA_VISIBLE_DEVICES of every process that built the agent, but this one."""
    reports = {int(p.stem): p.read_text() for p in report_dir.glob("*.txt")}
    reports.pop(os.getpid(), None)  # the driver builds the agent too, before any worker starts
    return reports


def test_a_two_worker_pool_puts_each_worker_on_its_own_gpu(tmp_path, monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")  # fake GPUs: only the variable is read
    reports = tmp_path / "reports"
    reports.mkdir()
    config = ScoreConfig(agent=AGENT, agent_options=(("report_dir", str(reports)),), num_scenes=2, record=False)
    result = run(config, Execution(workers=2, batch_size=1), tmp_path / "run")
    assert result.summary["num_scenes"] == 2
    seen = _seen(reports)
    assert len(seen) == 2, seen
    assert sorted(seen.values()) == ["0", "1"]  # exactly one each, and different


def test_a_cpu_agent_leaves_the_workers_environment_alone(tmp_path, monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")
    reports = tmp_path / "reports"
    reports.mkdir()
    options = (("device", "cpu"), ("report_dir", str(reports)))
    config = ScoreConfig(agent=AGENT, agent_options=options, num_scenes=2, record=False)
    run(config, Execution(workers=2, batch_size=1), tmp_path / "run")
    assert sorted(_seen(reports).values()) == ["0,1", "0,1"]


def test_gpus_per_worker_reaches_the_ray_actor_options():
    ray = pytest.importorskip("ray")
    options = actor_options(Execution(backend="ray", workers=2, gpus_per_worker=0.5))
    assert options["num_gpus"] == 0.5
    assert "num_gpus" not in actor_options(Execution(backend="ray"))  # 0: Ray's default, none requested
    actor_class = ray.remote(**options)(type("Host", (), {}))  # what ray_backend.run builds; no ray.init
    assert actor_class._default_options["num_gpus"] == 0.5


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"backend": "ray", "gpus_per_worker": -1}, ">= 0"),
        ({"backend": "ray", "gpus_per_worker": float("nan")}, ">= 0"),
        ({"backend": "ray", "gpus_per_worker": 1.5}, "whole number"),
        ({"backend": "local", "gpus_per_worker": 0.5}, "ray backend only"),
    ],
)
def test_bad_gpus_per_worker_is_a_clear_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Execution(**kwargs)


def test_gpus_per_worker_never_changes_the_config_hash():
    config = ScoreConfig(agent="constant_velocity", suite="mini")
    identity = json.dumps(config.identity("sha"))
    assert "gpus" not in identity and "workers" not in identity  # execution is not part of it
    Execution(backend="ray", gpus_per_worker=2)
    assert config.config_hash("sha") == ScoreConfig(agent="constant_velocity", suite="mini").config_hash("sha")
