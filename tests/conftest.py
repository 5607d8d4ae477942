"""Shared fixtures: headless rendering, small generated scenes cached per session."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # never "dummy": blank frames
# pytest -n 2 already fills both cores: a second torch/BLAS thread per worker only oversubscribes
# them (a 3 s test measured 74 s when two torch tests met), as `make test` also sets.
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_collection_modifyitems(config, items):
    """Start the files marked ``slow`` first.

    ``pytest -n 2 --dist loadfile`` hands out files in collection order; the slowest (real
    processes, Ray, training) sit late alphabetically and used to leave one worker running
    alone at the end. Longest first keeps both busy.
    """
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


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
    """Each test process keeps its reference cache in a temporary directory, never the user's."""
    os.environ["METIS_EVAL_CACHE"] = str(tmp_path_factory.mktemp("reference-cache"))
