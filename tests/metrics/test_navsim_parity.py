"""Parity with NAVSIM v2.2's own PDM-Closed and scorer on the 24 shipped mini scenes (144 frames).

The fixture (``tests/fixtures/navsim/pdm_closed_mini.json``, see its README) holds what NAVSIM's
unchanged code computed on these scenes: PDM-Closed's chosen proposal, its poses and IDM speeds,
its 15 internal scores, starting lane and speed limit, the re-simulated reference's sub-scores
and raw progress, the EP normaliser, and the sub-scores and EPDMS of two plans (the logged
human and constant velocity) with NAVSIM's human filter and two-frame EC.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from metrics.scoring import ScoringOptions, reference_plan, score_two_stage, two_stage_frames
from scenarios.geometry import to_local
from scenarios.suites import load_suite

FIXTURE = Path(__file__).parents[1] / "fixtures" / "navsim" / "pdm_closed_mini.json"
KEYS = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")


@functools.cache
def fixture() -> dict[str, list[dict]]:
    frames: dict[str, list[dict]] = {}
    for frame in json.loads(FIXTURE.read_text())["frames"]:
        frames.setdefault(frame["scene_id"], []).append(frame)
    return frames


def human_plan(parent, spec) -> np.ndarray:
    """The parent's logged poses 0.5 .. 4 s ahead, seen from the frame's ego (the ``human`` agent's plan)."""
    scene = spec.scenario
    step = scene.current_index
    return to_local(parent.ego.states[step + 5 * np.arange(1, 9), :3], scene.ego.states[step, :3])


def cv_plan(parent, spec) -> np.ndarray:
    speed = spec.scenario.ego.states[spec.scenario.current_index, 3]
    t = np.arange(1, 9) * 0.5
    return np.stack([speed * t, 0 * t, 0 * t], axis=1)


def reference_of(spec, options: ScoringOptions):
    scene = spec.scenario
    start = scene.current_index
    return reference_plan(scene, start, scene.ego.states[start], scene.tracks.window(start, 1), options)


@pytest.mark.parametrize("scene_id", sorted(fixture()))
def test_pdm_closed_and_plan_scores_match_navsim(scene_id):
    scene = load_suite("mini").load(scene_id)
    frames = fixture()[scene_id]
    assert scene.content_hash == frames[0]["content_hash"], "the shipped mini scene changed: the fixture is stale"
    specs = {spec.key: spec for spec in two_stage_frames(scene)}
    scored = {
        kind: score_two_stage(scene, {key: plan(scene, spec) for key, spec in specs.items()})
        for kind, plan in (("human", human_plan), ("cv", cv_plan))
    }
    for want in frames:
        where = f"{scene_id} {want['frame']}"
        pdm = want["pdm_closed"]
        got = reference_of(specs[want["frame"]], ScoringOptions())
        rows = np.array(pdm["states"])
        assert got.best == pdm["proposal_index"], where
        assert got.context.starting_lane == pdm["starting_lane_id"], where
        assert got.speed_limit == pytest.approx(pdm["speed_limit_mps"], abs=1e-12), where
        np.testing.assert_allclose(got.poses[:41, :2], rows[:, 1:3], atol=0.01, rtol=0, err_msg=where)  # 1 cm
        np.testing.assert_allclose(got.velocities[:41], rows[:, 7], atol=1e-6, rtol=0, err_msg=where)
        np.testing.assert_allclose(got.scores, pdm["proposal_scores"], atol=1e-6, rtol=0, err_msg=where)
        human = scored["human"].frames[want["frame"]]
        assert human.details["ep.reference_raw_progress_m"] == pytest.approx(pdm["progress_raw_m"], abs=1e-6), where
        for key in KEYS[:-1]:
            tol = 1e-6 if key == "EP" else 0.0
            assert human.reference[key.lower()] == pytest.approx(pdm["reference_metrics"][key], abs=tol), (where, key)
        for kind in ("human", "cv"):
            frame = scored[kind].frames[want["frame"]]
            plan = want["plans"][kind]
            for key in KEYS:
                tol = 1e-6 if key == "EP" else 0.0  # binary and ternary metrics exactly
                assert frame.subscores[key.lower()] == pytest.approx(plan["metrics"][key], abs=tol), (where, kind, key)
            assert frame.epdms == pytest.approx(plan["epdms"], abs=1e-6), (where, kind)
            assert frame.details["ep.normaliser_m"] == pytest.approx(want["ep_normaliser_m"][kind], abs=1e-6)
            assert (frame.human is not None) == plan["human_filter_applied"], (where, kind)
            for key in KEYS[:-1]:
                tol = 1e-6 if key == "EP" else 0.0
                raw = plan["metrics_before_human_filter"][key]
                assert frame.raw[key.lower()] == pytest.approx(raw, abs=tol), (where, kind, "before filter", key)


def test_the_textbook_lqr_does_not_reproduce_navsim():
    """``lqr = "corrected"`` is a real alternative: on these scenes it moves EP and the reference (section 10)."""
    scene = load_suite("mini").load("mini-00023-roundabout")
    want = fixture()["mini-00023-roundabout"][0]
    spec = two_stage_frames(scene)[0]
    navsim = reference_of(spec, ScoringOptions())
    corrected = reference_of(spec, ScoringOptions(lqr="corrected"))
    np.testing.assert_allclose(navsim.scores, want["pdm_closed"]["proposal_scores"], atol=1e-6)
    assert np.max(np.abs(corrected.scores - navsim.scores)) > 1e-4
    plans = {key: human_plan(scene, s) for key, s in ((s.key, s) for s in two_stage_frames(scene))}
    ep = score_two_stage(scene, plans, ScoringOptions(lqr="corrected")).frames["orig"].subscores["ep"]
    assert abs(ep - want["plans"]["human"]["metrics"]["EP"]) > 1e-4
