"""Shared fixtures: headless rendering, small generated scenes cached per session."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # never "dummy": blank frames
# pytest -n 2 already fills both cores: a second torch/BLAS thread per worker only oversubscribes
# them (a 3 s test measured 74 s when two torch tests met), as `make test` also sets.
os.environ.setdefault("OMP_NUM_THREADS", "1")


SHARED_SESSION_FIXTURES = ("generated_scenes",)
"""Session fixtures worth building once per run, not once per xdist worker: their tests share a group."""


def pytest_collection_modifyitems(config, items):
    """Start the slow files first, and keep tests together only where they share set-up.

    ``make test`` runs ``pytest -n 2 --dist loadgroup``: a test in the group of its file goes to
    the same worker as the rest of the file, so a module-scoped fixture (a scored run, a
    browser, an import of the real samples) is built once. The tests of a fixture in
    ``SHARED_SESSION_FIXTURES`` (the generated scenes, 7-10 s of a 2-core machine) share one
    group across their files, for the same reason. Every other test is handed out on its own,
    so one worker no longer runs a whole slow file while the other idles. The files marked
    ``slow`` sit late alphabetically; longest first keeps both workers busy to the end.
    """
    for item in items:
        group = _shared_setup_group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def _shared_setup_group(item) -> str | None:
    """The group of the tests this one shares a fixture built once with (None: it shares none)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    shared = [name for name in SHARED_SESSION_FIXTURES if name in info.names_closure]
    if shared:
        return shared[0]
    defs = [d for ds in info.name2fixturedefs.values() for d in ds]
    return item.module.__name__ if any(d.scope in ("module", "package") for d in defs) else None


@pytest.fixture(scope="session")
def generated_scenes():
    """One generated scene per scenario type (seeded), built once per test session."""
    from scenarios.generation.generate import SceneRejected, generate_scene
    from scenarios.types import DRIVING_TYPES

    scenes = {}
    for scene_type in DRIVING_TYPES:
        for seed in range(40):
            try:
                scenes[scene_type] = generate_scene(scene_type, 7000 + seed, f"test-{scene_type.value}").scenario
                break
            except SceneRejected:
                continue
    return scenes


@pytest.fixture(autouse=True, scope="session")
def _private_reference_cache(tmp_path_factory):
    """The test processes keep their reference cache in a temporary directory, never the user's.

    Both xdist workers share one (the parent of their base temporary directories is the run's):
    an entry is written to a temporary file and renamed, so a reference built by one worker is
    read by the other instead of being built twice.
    """
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    cache = root / "reference-cache"
    cache.mkdir(exist_ok=True)
    os.environ["METIS_EVAL_CACHE"] = str(cache)


@pytest.fixture(autouse=True, scope="session")
def _fork_server(_private_reference_cache):
    """Under ``make test`` (xdist), each worker's fork server starts preloaded for every kind of run.

    A process's first run starts its fork server with what that run's workers use
    (:func:`metis_eval.runs.pool.preload`), and the server serves every later run: were a
    worker's first run a walk, each later drive's workers would import the scorer and
    highway-env themselves (seconds each on 2 cores). A single test file run without xdist
    starts its server as a user's process does.
    """
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    from metis_eval.runs import ScoreConfig
    from metis_eval.runs.pool import worker_context

    # Metis's: its workers (and the distributed tests' ranks, forked from the same server) start
    # with the model code imported, as a Metis run's do (pytest has torch imported already). The
    # ranks' own imports too (dynamo, which AdamW imports, and FSDP): the two DDP and four FSDP
    # ranks imported them each (1.5-2 s a rank on 2 cores); the server imports them once.
    config = ScoreConfig(agent="metis", suite="mini", mode="closed-loop", traffic="navsim-idm")
    worker_context([config], modules=["torch._dynamo", "torch.distributed.fsdp"])
