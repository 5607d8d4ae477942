"""Identical scores, summaries and MCAP payloads whatever the workers, batch size or backend."""

from __future__ import annotations

from pathlib import Path

import pytest

from metis_eval.runs import Execution, ScoreConfig, run
from tests.fixtures.recordings import payloads

pytestmark = pytest.mark.slow  # started first (tests/conftest.py)


@pytest.fixture(scope="module")
def ray_up():
    """One private Ray for this module's runs on the Ray backend, started once and shut down after them.

    Started as a run starts it (``metis_eval.runs.ray_backend``: local-only, loopback, no
    dashboard); a run that finds Ray up uses it and leaves it running, so these tests pay one
    Ray start (seconds on 2 cores), not one each. Module-scoped, not session-scoped: an idle
    private Ray still costs about 8% of a core (its agents and idle workers), which the rest of
    the suite should not pay. The tests of Ray's own start (privacy, the driver left as it was)
    run it in a process of their own.
    """
    pytest.importorskip("ray")
    import ray

    from metis_eval.runs.ray_backend import _init

    started = _init(None, 2)
    yield
    if started:
        ray.shutdown()


def _payloads(run_dir: Path) -> dict[str, list]:
    """Every recording's messages, wall-clock fields removed."""
    return {path.name: payloads(path) for path in sorted((run_dir / "recordings").glob("*.mcap"))}


@pytest.mark.parametrize("agent", ["metis", "pdm_closed"])
def test_scores_and_recordings_do_not_depend_on_workers_batch_size_or_backend(tmp_path, agent, ray_up):
    # Three samples still draw from each scene's own noise stream and pick a medoid, at a quarter
    # of the default twelve's cost.
    options = (("steps", 2), ("num_samples", 3)) if agent == "metis" else ()
    # Two scenes: a worker's second scene, a batch of two and a chunk split across workers all
    # occur; the golden tables pin the numbers themselves, run after run.
    config = ScoreConfig(agent=agent, suite="mini", num_scenes=2, traffic="reactive", agent_options=options)
    layouts = {
        "in-process, batch 1": Execution(isolate=False, batch_size=1),
        "1 worker, batch 2": Execution(workers=1, batch_size=2),
        "2 workers, batch 1": Execution(workers=2, batch_size=1),
        "ray, 2 actors, batch 1": Execution(workers=2, batch_size=1, backend="ray"),
    }
    results = {name: run(config, execution, tmp_path / str(i)) for i, (name, execution) in enumerate(layouts.items())}
    reference_name, reference = next(iter(results.items()))
    rows = [(r.scene_id, r.epdms, r.subscores, r.stages, r.digest()) for r in reference.rows]
    payload = _payloads(reference.run_dir)
    assert len(payload) == 2
    for name, result in results.items():
        assert [(r.scene_id, r.epdms, r.subscores, r.stages, r.digest()) for r in result.rows] == rows, name
        assert result.config_hash == reference.config_hash and result.summary == reference.summary, name
        assert _payloads(result.run_dir) == payload, f"{name} vs {reference_name}"


def test_walks_do_not_depend_on_workers_or_backend(tmp_path, ray_up):
    """Walking runs share the pool and the Ray actors: the same rows and file bytes whatever runs them."""
    config = ScoreConfig(agent="straight_to_target", suite="citywalk-mini", mode="closed-loop", num_scenes=3)
    layouts = {
        "in-process": Execution(isolate=False),
        "2 workers": Execution(workers=2, batch_size=1),
        "ray, 2 actors": Execution(workers=2, batch_size=1, backend="ray"),
    }
    results = {name: run(config, execution, tmp_path / str(i)) for i, (name, execution) in enumerate(layouts.items())}
    reference = next(iter(results.values()))
    assert [r.task for r in reference.rows] == ["walk"] * 3
    files = {p.name: p.read_bytes() for p in sorted((reference.run_dir / "recordings").glob("*.mcap"))}
    assert len(files) == 3
    for name, result in results.items():
        assert [(r.scene_id, r.details, r.digest()) for r in result.rows] == [
            (r.scene_id, r.details, r.digest()) for r in reference.rows
        ], name
        assert result.config_hash == reference.config_hash and result.summary == reference.summary, name
        assert {p.name: p.read_bytes() for p in sorted((result.run_dir / "recordings").glob("*.mcap"))} == files, name
