"""benchmarks/paired_difference.py reads run folders and never creates one."""

import pytest

from tests.benchmark_scripts import load_benchmark


def _script():
    return load_benchmark("paired_difference")


def test_a_folder_that_is_not_a_run_is_named_and_left_alone(tmp_path):
    missing = tmp_path / "runs" / "no such entry"
    with pytest.raises(SystemExit, match=r"no such entry: no results.sqlite \(not a run directory"):
        _script().scene_scores(str(missing))
    assert not missing.exists()  # opening a store there would have created an empty database


def test_common_keeps_only_the_scenes_both_runs_hold():
    a, b = _script().common_scenes({"s1": 0.5, "s2": 1.0, "s3": 0.2}, {"s1": 0.25, "s2": 0.0})
    assert a == {"s1": 0.5, "s2": 1.0} and b == {"s1": 0.25, "s2": 0.0}


def test_each_run_comes_with_its_own_interval_around_its_mean():
    headline = _script().run_headline({"agent": "metis"}, [0.0, 0.5, 1.0, 1.0])
    low, high = headline["ci95"]
    assert headline["agent"] == "metis" and headline["epdms"] == pytest.approx(0.625)
    assert 0.0 <= low < 0.625 < high <= 1.0


def test_a_constant_run_has_a_zero_width_interval():
    assert _script().run_headline({"agent": "human"}, [0.8] * 5)["ci95"] == pytest.approx([0.8, 0.8])


def test_exclude_leaves_out_the_scenes_another_run_holds():
    kept = _script().without_scenes({"s1": 0.5, "s2": 1.0, "s3": 0.2}, {"s1", "s9"})
    assert kept == {"s2": 1.0, "s3": 0.2}
