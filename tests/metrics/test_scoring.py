"""The scoring entry points: plan validation, the filter, two-stage structure, closed-loop stages, PDM-Closed."""

from __future__ import annotations

import re

import numpy as np
import pytest

from metrics.registry import METRICS, MetricRegistry
from metrics.scoring import (
    PlanError,
    ScoringOptions,
    plan_pair_ec,
    reference_plan,
    score_frame,
    score_stage,
    score_two_stage,
    simulate_from,
    two_stage_frames,
    validate_plan,
)
from scenarios.testing import world_w_scenario
from scenarios.types import AgentType

STRAIGHT = np.array([[5.0 * k, 0.0, 0.0] for k in range(1, 9)])


@pytest.mark.parametrize(
    ("plan", "needle"),
    [
        (np.full((8, 3), np.nan), "finite"),
        (np.full((8, 3), np.inf), "finite"),
        (np.zeros((7, 3)), "shape (8, 3)"),
        (np.zeros((8, 2)), "shape (8, 3)"),
        ("forward", "numbers"),
        (np.array([[1e5 * k, 0.0, 0.0] for k in range(1, 9)]), "plausible"),
        (np.array([[0.0, 0.0, 100.0]] * 8), "heading"),
    ],
)
def test_bad_plans_raise_before_simulation(plan, needle):
    scene = world_w_scenario()
    with pytest.raises(PlanError, match=re.escape(needle)):
        score_frame(scene, plan)
    assert issubclass(PlanError, ValueError)


def test_valid_plan_is_returned_as_float_array():
    assert validate_plan(STRAIGHT.tolist()).dtype == np.float64


def test_a_clean_straight_drive_loses_only_progress_to_the_faster_reference():
    frame = score_frame(world_w_scenario(), STRAIGHT)  # 10 m/s where the limit is 15 m/s
    assert {k: v for k, v in frame.subscores.items() if k != "ep"} == dict.fromkeys(
        ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc"), 1.0
    )
    reference = frame.reference_states[-1, 0] - frame.reference_states[0, 0]
    assert reference > 40.0 and frame.subscores["ep"] == pytest.approx(40.0 / reference, rel=1e-6)
    assert frame.epdms == pytest.approx((5 * frame.subscores["ep"] + 5 + 2 + 2) / 14)
    assert frame.states.shape == (41, 11) and frame.reference_states.shape == (41, 11)
    assert all(step == -1 for name, step in frame.first_steps.items())


def test_collision_is_reported_with_its_step_and_track():
    scene = world_w_scenario(boxes=[{"x": 30.0, "y": 0.0, "length": 4.0, "width": 2.0}])
    frame = score_frame(scene, STRAIGHT, options=ScoringOptions(human_filter="off"))
    assert frame.raw["nc"] == 0.0 and frame.epdms == 0.0
    assert frame.first_steps["nc"] > 0 and frame.details["nc.track_id"] == 1.0


def test_filter_forgives_what_the_human_also_fails():
    # The logged human drives at 10 m/s straight into a stopped car too: NC and TTC are forgiven.
    scene = world_w_scenario(boxes=[{"x": 30.0, "y": 0.0}])
    post = score_frame(scene, STRAIGHT)
    assert post.human["nc"] == 0.0 and {"nc", "ttc"} <= set(post.filtered)
    assert post.subscores["nc"] == 1.0 and post.epdms > 0.0
    pre = score_frame(scene, STRAIGHT, options=ScoringOptions(human_filter="pre_fix"))
    assert pre.subscores["nc"] == 1.0 and pre.epdms == 0.0
    off = score_frame(scene, STRAIGHT, options=ScoringOptions(human_filter="off"))
    assert off.subscores["nc"] == 0.0 and off.filtered == ()


def test_synthetic_scenes_are_not_filtered():
    scene = world_w_scenario(variants=2)
    synthetic = scene.stage2_scenario(0)
    assert score_frame(synthetic, STRAIGHT).human is None


def test_ep_normalises_against_pdm_closed():
    scene = world_w_scenario(speed=10.0)
    slow = np.array([[2.0 * k, 0.0, 0.0] for k in range(1, 9)])
    frame = score_frame(scene, slow, options=ScoringOptions(human_filter="off"))
    assert 0.0 < frame.subscores["ep"] < 1.0
    reference_progress = frame.reference_states[-1, 0] - frame.reference_states[0, 0]
    assert frame.details["ep.normaliser_m"] == pytest.approx(reference_progress, rel=1e-6)


def _pdm(scene):
    start = scene.current_index
    return reference_plan(scene, start, scene.ego.states[start], scene.tracks.window(start, 1), ScoringOptions())


def test_pdm_closed_stops_for_a_stopped_vehicle_and_cruises_otherwise():
    free = _pdm(world_w_scenario(speed=10.0))
    assert free.states[-1, 0] > 30.0 and abs(free.states[-1, 1]) < 1.0
    blocked = _pdm(world_w_scenario(speed=10.0, boxes=[{"x": 30.0, "y": 0.0}]))
    front = blocked.states[:, 0] + 4.049
    assert front.max() < 28.0  # stops behind the car's rear at x = 28
    assert blocked.proposal_poses.shape == (15, 41, 3) and blocked.scores.shape == (15,)


def test_two_stage_needs_a_plan_for_every_frame():
    scene = world_w_scenario(variants=3)
    keys = [f.key for f in two_stage_frames(scene)]
    assert keys == ["orig", "prev", "s2/0", "s2/0/prev", "s2/1", "s2/1/prev", "s2/2", "s2/2/prev"]
    with pytest.raises(PlanError, match="no plan for frame"):
        score_two_stage(scene, {"orig": STRAIGHT})


def test_two_stage_weights_favour_the_nearest_start():
    scene = world_w_scenario(variants=3)  # variant k starts 0.2 k m to the left of the expert at 4 s
    plans = {f.key: STRAIGHT for f in two_stage_frames(scene)}
    result = score_two_stage(scene, plans)
    w = result.epdms.weights_now
    assert w[0] > w[1] > w[2] and w.sum() == pytest.approx(1.0)
    assert 0.0 <= result.epdms.combined <= 1.0
    assert set(result.stage_one) >= {"nc", "ep", "ec"} and "ec" in result.frames["orig"].subscores


def test_closed_loop_stage_scores_the_executed_states():
    scene = world_w_scenario(speed=10.0)
    start = scene.current_index
    executed = scene.ego.states[start : start + 41]
    frames = scene.tracks.window(start, 50)
    plans = [simulate_from(executed[5 * k], STRAIGHT) for k in range(8)]
    stage = score_stage(scene, start, executed, frames, history=None, plan_states=plans, human=True)
    assert stage.subscores["ec"] == 1.0 and stage.subscores["nc"] == 1.0 and stage.subscores["dac"] == 1.0
    reference = stage.reference_states[-1, 0] - stage.reference_states[0, 0]
    assert stage.subscores["ep"] == pytest.approx(40.0 / reference, rel=1e-6)
    assert stage.epdms == pytest.approx((5 * stage.subscores["ep"] + 11) / 16)
    assert plan_pair_ec(plans[:1]) is None


def test_registry_fails_loudly():
    with pytest.raises(KeyError, match="did you mean 'ttc'"):
        METRICS.get("tcc")
    registry = MetricRegistry()

    @registry.register("x", values="binary")
    def metric_x(inputs):
        return None

    with pytest.raises(ValueError, match="already registered"):
        registry.register("x", values="binary")(metric_x)
    with pytest.raises(ValueError, match="values must be"):
        registry.register("y", values="percent")
    assert [spec.name for spec in METRICS.resolve(["ep"])][-1] == "ep"
    assert set(METRICS.names()) >= {"nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "c", "ep_v1", "ttc_v1"}


def test_static_object_ahead_scores_half():
    scene = world_w_scenario(boxes=[{"x": 30.0, "y": 0.0, "type": AgentType.STATIC, "length": 0.5, "width": 0.5}])
    frame = score_frame(scene, STRAIGHT, options=ScoringOptions(human_filter="off"))
    assert frame.subscores["nc"] == 0.5
