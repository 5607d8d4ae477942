"""The expert's logged drive against constant velocity on the shipped mini suite (pseudo mode, log replay)."""

from __future__ import annotations

import numpy as np
import pytest

from metrics.scoring import score_two_stage, two_stage_frames
from scenarios.geometry import to_local
from scenarios.suites import load_suite


def expert_plan(parent, frame):
    """The logged future poses (world) in the frame's ego frame; stage-2 frames rejoin the log."""
    start = frame.scenario.current_index
    return to_local(parent.ego.states[start + 5 * np.arange(1, 9), :3], frame.scenario.current_ego_state[:3])


def constant_velocity_plan(frame):
    v = frame.scenario.current_ego_state[3]
    return np.array([[0.5 * k * v, 0.0, 0.0] for k in range(1, 9)])


@pytest.fixture(scope="module")
def results():
    suite = load_suite("mini")
    rows = []
    for scene_id in suite.scene_ids:
        scene = suite.load(scene_id)
        frames = two_stage_frames(scene)
        expert = score_two_stage(scene, {f.key: expert_plan(scene, f) for f in frames})
        cv = score_two_stage(scene, {f.key: constant_velocity_plan(f) for f in frames})
        rows.append((scene_id, expert, cv))
    return rows


def test_expert_log_scores_at_least_088_on_mini(results):
    stage_one = np.mean([expert.epdms.stage_one for _, expert, _ in results])
    assert stage_one >= 0.88, stage_one


def test_constant_velocity_scores_clearly_lower(results):
    expert = np.mean([e.epdms.stage_one for _, e, _ in results])
    cv = np.mean([c.epdms.stage_one for _, _, c in results])
    assert expert - cv >= 0.1, (expert, cv)
    combined_expert = np.mean([e.epdms.combined for _, e, _ in results])
    combined_cv = np.mean([c.epdms.combined for _, _, c in results])
    assert combined_expert - combined_cv >= 0.2, (combined_expert, combined_cv)


def test_no_score_is_ever_nan(results):
    for _, expert, cv in results:
        for result in (expert, cv):
            values = [result.epdms.combined, result.epdms.stage_one, result.epdms.stage_two, result.pdms]
            values += [v for frame in result.frames.values() for v in frame.subscores.values()]
            assert np.all(np.isfinite(values))
