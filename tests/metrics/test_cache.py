"""The reference cache: cold and warm, a damaged or tampered entry rebuilt, a changed key not reused, the CLI."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app
from metrics import cache
from metrics.options import ScoringOptions
from metrics.protocols import two_stage_frames
from metrics.scoring import score_two_stage
from scenarios.suites import load_suite


@pytest.fixture()
def root(tmp_path, monkeypatch):
    monkeypatch.setenv("METIS_EVAL_CACHE", str(tmp_path / "cache"))
    cache.forget_memory()
    yield tmp_path / "cache"
    cache.forget_memory()


@pytest.fixture(scope="module")
def scene():
    return load_suite("mini").load("mini-00004-hard_brake_ahead")


def _plans(scene):
    return {
        f.key: f.scenario.human_future_poses if f.key == "orig" else np.zeros((8, 3)) for f in two_stage_frames(scene)
    }


def _same(a, b) -> bool:
    arrays_a, arrays_b = cache.to_arrays(a), cache.to_arrays(b)
    return arrays_a.keys() == arrays_b.keys() and all(
        np.array_equal(arrays_a[k], arrays_b[k], equal_nan=arrays_a[k].dtype.kind == "f") for k in arrays_a
    )


def test_a_cold_cache_is_built_and_a_warm_one_is_read_without_rebuilding(root, scene, monkeypatch):
    specs = two_stage_frames(scene)
    cold = cache.references_for(specs, ScoringOptions())
    files = sorted(root.rglob("*.npz"))
    assert len(files) == len(specs) and not list(root.rglob("*.tmp"))
    cache.forget_memory()

    def refuse(*args, **kwargs):
        raise AssertionError("a warm cache must not rebuild")

    monkeypatch.setattr(cache, "build_references", refuse)
    warm = cache.references_for(specs, ScoringOptions())
    assert all(_same(a, b) for a, b in zip(cold, warm, strict=True))


def test_scores_from_a_warm_cache_equal_scores_without_one(root, scene):
    with_cache = score_two_stage(scene, _plans(scene))
    cache.forget_memory()
    warm = score_two_stage(scene, _plans(scene))
    uncached = score_two_stage(scene, _plans(scene), ScoringOptions(cache=False))
    for result in (warm, uncached):
        assert result.epdms.combined == with_cache.epdms.combined
        assert {k: f.subscores for k, f in result.frames.items()} == {
            k: f.subscores for k, f in with_cache.frames.items()
        }


@pytest.mark.parametrize("damage", ["garbage", "truncated", "tampered"])
def test_a_damaged_entry_is_detected_and_rebuilt(root, scene, damage):
    (spec,) = two_stage_frames(scene)[:1]
    options = ScoringOptions()
    (built,) = cache.references_for([spec], options)
    path = cache.entry_path(cache.entry_key(spec, options))
    if damage == "garbage":
        path.write_bytes(b"not an npz at all")
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[:300])
    else:  # a float changed, the digest left as it was
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        arrays["floats"] = arrays["floats"].copy()
        arrays["floats"][7] += 1.0
        np.savez(path, **arrays)
    assert cache.load(cache.entry_key(spec, options)) is None  # never trusted
    cache.forget_memory()
    (rebuilt,) = cache.references_for([spec], options)
    assert _same(built, rebuilt) and cache.load(cache.entry_key(spec, options)) is not None


def test_a_changed_key_is_not_reused(root, scene, monkeypatch):
    (spec,) = two_stage_frames(scene)[:1]
    navsim = cache.entry_key(spec, ScoringOptions())
    corrected = cache.entry_key(spec, ScoringOptions(lqr="corrected"))
    reactive = cache.entry_key(spec, ScoringOptions.for_traffic("navsim-idm"))
    assert len({cache.entry_path(k) for k in (navsim, corrected, reactive)}) == 3
    cache.references_for([spec], ScoringOptions())
    monkeypatch.setattr(cache, "evaluator_version", lambda: "99.0")
    assert cache.load(cache.entry_key(spec, ScoringOptions())) is None  # another version: another key
    stored = cache.entry_path(navsim)
    moved = cache.entry_path(cache.entry_key(spec, ScoringOptions()))
    moved.parent.mkdir(parents=True, exist_ok=True)
    moved.write_bytes(stored.read_bytes())  # an entry under the wrong name is refused by its stored key
    assert cache.load(cache.entry_key(spec, ScoringOptions())) is None


def test_scenarios_cache_builds_a_suite_ahead_of_time(root):
    # Nine scenes (what `score --num-scenes 9` runs): two chunks (of up to 8 scenes) for the two
    # workers, the same wiring as the whole suite's three.
    result = CliRunner().invoke(app, ["scenarios", "cache", "--suite", "mini", "--workers", "2", "--num-scenes", "9"])
    assert result.exit_code == 0, result.output
    assert "references ready for 9 scenes" in result.output
    assert len(list(root.rglob("*.npz"))) == 9 * 13  # 12 two-stage frames and stage 1 per scene
    again = CliRunner().invoke(app, ["scenarios", "cache", "--suite", "mini", "--protocol", "three-stage"])
    assert again.exit_code != 0 and "expected one-stage or two-stage" in again.output
