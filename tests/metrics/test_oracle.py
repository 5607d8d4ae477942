"""``metrics.oracle``: the oracle best-of-N rule's candidate scores against the log, on shipped mini scenes."""

from __future__ import annotations

import numpy as np
import pytest

from metrics.options import PlanError
from metrics.oracle import best_candidate, candidate_epdms, is_logged_state
from metrics.protocols import two_stage_frames
from metrics.scoring import ScoringOptions, score_frame, score_stage, simulate_from
from metrics.traffic import traffic_policy
from metrics.world import FRAMES_V1, remove_initial_overlaps
from scenarios.geometry import to_local
from scenarios.suites import load_suite

NO_FILTER = ScoringOptions(human_filter="off")


@pytest.fixture(scope="module")
def mini():
    return load_suite("mini")


def _start(scene):
    """(step, ego state) of a scene's current frame: a logged start."""
    return scene.current_index, scene.current_ego_state


def _logged_future(parent, scene) -> np.ndarray:
    """(8, 3) the parent's logged poses 0.5 .. 4 s after the scene's current step, in its current ego frame."""
    idx = scene.current_index + 5 * np.arange(1, 9)
    return to_local(parent.ego.states[idx, :3], scene.current_ego_state[:3])


def _constant_velocity(scene) -> np.ndarray:
    v = scene.current_ego_state[3]
    return np.array([[0.5 * k * v, 0.0, 0.0] for k in range(1, 9)])


def _swerve(scene) -> np.ndarray:
    """Straight on at the current speed while turning hard left: off the road within 4 s."""
    v = scene.current_ego_state[3]
    return np.array([[0.5 * k * v, 0.25 * k * k, 0.1 * k] for k in range(1, 9)])


def _faster(plan: np.ndarray, factor: float) -> np.ndarray:
    """The same path shape, every pose ``factor`` times as far (poses only scaled, headings kept)."""
    out = plan.copy()
    out[:, :2] *= factor
    return out


BAD_PLANS = {
    # The logged drive changes lane around a static obstacle; straight on at constant speed hits it (NC 0.5).
    "into the stopped obstacle": ("mini-00019-stopped_obstacle", _constant_velocity, "nc", 0.5),
    "off the road": ("mini-00019-stopped_obstacle", _swerve, "dac", 0.0),
    # The logged drive stretched 1.8 times runs into the braking vehicle 36 m ahead (NC 0).
    "into the vehicle ahead": ("mini-00004-hard_brake_ahead", lambda s: _faster(s.human_future_poses, 1.8), "nc", 0.0),
}


@pytest.mark.parametrize("case", sorted(BAD_PLANS))
def test_the_logged_future_beats_a_plan_that_crashes_or_leaves_the_road(mini, case):
    scene_id, make_bad, metric, value = BAD_PLANS[case]
    scene = mini.load(scene_id)
    bad, human = make_bad(scene), scene.human_future_poses
    assert score_frame(scene, bad, options=NO_FILTER).raw[metric] == value  # the plan does what the case says
    scores = candidate_epdms(scene, *_start(scene), np.stack([bad, human]))
    assert scores.shape == (2,) and scores[1] > scores[0] + 0.4, scores
    assert best_candidate(scores) == 1


def _frames(mini):
    """(id, scene, step, plans) of logged starts of every kind: t0, t - 0.5 s, a synthetic stage-2 start, a late one."""
    cut_in, following = mini.load("mini-00003-cut_in"), mini.load("mini-00000-following")
    frames = {f.key: f.scenario for f in two_stage_frames(cut_in)}
    late = following.reanchored(following.num_steps - 10)  # the log ends 1 s into the plan
    out = []
    for name, parent, scene in (
        ("cut_in/orig", cut_in, frames["orig"]),
        ("cut_in/prev", cut_in, frames["prev"]),
        ("cut_in/s2/1", cut_in, frames["s2/1"]),
        ("following/late", following, late),
    ):
        future = _logged_future(parent, scene) if scene.current_index + 40 < parent.num_steps else None
        plans = [_constant_velocity(scene), _swerve(scene)] + ([future] if future is not None else [])
        out.append((name, scene, plans))
    return out


def test_a_single_candidate_scores_exactly_what_score_frame_gives_with_the_filter_off(mini):
    # From a logged start the rule is the frame scorer without the human filter: the same
    # tracking (steering and yaw rates zeroed), world (50 log-replay frames, initial overlaps
    # removed, logged history), PDM-Closed reference and EP normaliser (the reference scored
    # next to the candidate here, its cached floor there: the same maximum). Measured: bit-identical.
    for name, scene, plans in _frames(mini):
        step, ego = _start(scene)
        assert is_logged_state(scene, step, ego), name
        for i, plan in enumerate(plans):
            expected = score_frame(scene, plan, options=NO_FILTER).epdms  # EC unknown: denominator 14
            got = candidate_epdms(scene, step, ego, plan[None])
            assert got.shape == (1,)
            assert abs(float(got[0]) - expected) <= 1e-12, (name, i, float(got[0]), expected)


def test_candidates_are_scored_each_in_its_own_world(mini):
    # EP normalises a world's proposals jointly: were the candidates one world, the faster one
    # (whose progress beats PDM-Closed's) would lower the slower one's EP.
    scene = mini.load("mini-00000-following")
    human = scene.human_future_poses
    fast = _faster(human, 1.3)
    frame = score_frame(scene, fast, options=NO_FILTER)
    assert frame.details["ep.raw_progress_m"] > frame.details["ep.reference_raw_progress_m"] + 1.0
    candidates = np.stack([human, fast, _swerve(scene), human])
    together = candidate_epdms(scene, *_start(scene), candidates)
    alone = np.array([candidate_epdms(scene, *_start(scene), c[None])[0] for c in candidates])
    np.testing.assert_allclose(together, alone, rtol=0.0, atol=1e-12)


def test_away_from_the_log_a_candidate_scores_what_score_stage_gives_its_drive(mini):
    # Closed loop once the ego left the log: tracked from the true state (steering carried
    # over), PDM-Closed planned there, no history (the log's past is not the ego's), no filter.
    scene = mini.load("mini-00003-cut_in")
    step, logged = _start(scene)
    ego = logged.copy()
    ego[1] += 0.4  # 0.4 m to the side of the log
    ego[7] = 0.02  # a little steering, which a logged start would zero
    assert not is_logged_state(scene, step, ego)
    frames = remove_initial_overlaps(scene.tracks.window(step, FRAMES_V1), ego)
    plans = [scene.human_future_poses, _constant_velocity(scene), _swerve(scene)]
    got = candidate_epdms(scene, step, ego, np.stack(plans))
    for i, plan in enumerate(plans):
        executed = simulate_from(ego, plan)
        stage = score_stage(scene, step, executed, frames, history=None, plan_states=[executed], human=False)
        assert abs(float(got[i]) - stage.epdms) <= 1e-12, (i, float(got[i]), stage.epdms)


def test_ties_go_to_the_lowest_index(mini):
    scene = mini.load("mini-00019-stopped_obstacle")
    human = scene.human_future_poses
    scores = candidate_epdms(scene, *_start(scene), np.stack([_swerve(scene), human, human]))
    assert scores[1] == scores[2] > scores[0]
    assert best_candidate(scores) == 1
    assert best_candidate(np.array([0.2, 0.7, 0.7, 0.1])) == 1
    assert best_candidate(np.zeros(3)) == 0


def test_bad_inputs_are_refused(mini):
    scene = mini.load("mini-00000-following")
    step, ego = _start(scene)
    plan = scene.human_future_poses
    with pytest.raises(PlanError, match=r"\(N >= 1, 8, 3\)"):
        candidate_epdms(scene, step, ego, plan)  # one plan, not a stack of them
    nan = np.stack([plan, plan])
    nan[1, 3, 0] = np.nan
    with pytest.raises(PlanError, match="candidate 1"):
        candidate_epdms(scene, step, ego, nan)
    with pytest.raises(ValueError, match="step"):
        candidate_epdms(scene, -1, ego, plan[None])
    with pytest.raises(ValueError, match="ego_state"):
        candidate_epdms(scene, step, ego[:3], plan[None])
    with pytest.raises(ValueError, match="logged agents"):
        candidate_epdms(scene, step, ego, plan[None], ScoringOptions(traffic=traffic_policy("reactive")))
    for bad in (np.array([]), np.array([0.5, np.nan])):
        with pytest.raises(ValueError, match="finite scores"):
            best_candidate(bad)
