"""benchmarks/stage_scores.py: each stage's own sub-scores, a failed scene counting 0."""

import pytest

from metis_eval.runs.store import SceneRow
from tests.benchmark_scripts import load_benchmark

KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")


def _script():
    return load_benchmark("stage_scores")


def _row(scene_id, kind, outcome, stage2_lk, stage2_epdms):
    ones = dict.fromkeys(KEYS, 1.0)
    stages = (
        {"stage": 1, "epdms": 0.9, "pdms": 0.9, "subscores": ones},
        {"stage": 2, "epdms": stage2_epdms, "pdms": stage2_epdms, "subscores": {**ones, "lk": stage2_lk}},
    )
    return SceneRow(
        config_hash="h", scene_id=scene_id, scenario_type=kind, scenario_hash="", file_sha256="",
        checkpoint_sha256="", agent="metis", suite="mini", mode="closed-loop", traffic="log",
        protocol="two-stage", outcome=outcome, error="", epdms=0.9 * stage2_epdms, pdms=0.0,
        subscores=ones, stages=stages if outcome == "scored" else (), recording="", attempts=1, wall_s=0.0,
    )  # fmt: skip


def test_stage_two_means_read_stage_two_and_a_failed_scene_counts_zero():
    rows = [
        _row("a", "merge", "scored", 0.0, 0.5),
        _row("b", "merge", "scored", 1.0, 0.7),
        _row("c", "turn", "timeout", 1.0, 1.0),
    ]
    script = _script()
    stage1, stage2 = script.stage_means(rows, 1), script.stage_means(rows, 2)
    assert stage1["lk"] == pytest.approx(2 / 3) and stage1["epdms"] == pytest.approx(0.6)
    assert stage2["lk"] == pytest.approx(1 / 3) and stage2["epdms"] == pytest.approx(0.4)
    assert script.by_type(rows, 2) == pytest.approx({"merge": 0.6, "turn": 0.0})


def test_a_folder_that_is_not_a_run_is_named_and_left_alone(tmp_path):
    with pytest.raises(SystemExit, match=r"no results\.sqlite"):
        _script().load_rows(str(tmp_path / "nothing"), None)
    assert not (tmp_path / "nothing").exists()
