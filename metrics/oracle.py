"""Oracle best-of-N: candidate plans scored as NAVSIM's metric cache would score each of them, against the log.

A selection rule that reads the ground truth (an upper bound, never a comparable entry): every
candidate is tracked by the LQR from the ego's actual state and scored with every v2 sub-score
among the logged agents from that step (log replay, initial overlaps removed), on the map, with
the logged lights, EP normalised against PDM-Closed planned once from the same state. EC needs
the previous plan, so candidates are ranked by EPDMS without it (the denominator 14 a
:class:`~metrics.scoring.FrameScore` has before EC is known). No human filter: the rule ranks
plans, it is not a score.

From a logged state (pseudo mode: ``orig``, ``prev``, every stage-2 start of its synthetic scene)
a candidate's value is exactly the ``epdms`` of :func:`metrics.scoring.score_frame` with the
filter off; from any other state (closed loop, once the ego left the log) it is exactly the
``epdms`` of :func:`metrics.scoring.score_stage` of the candidate's tracked drive
(:func:`metrics.scoring.simulate_from`) among the logged agents with initial overlaps removed,
without history and without the filter (PDM-Closed here sees the logged agents at the step
before overlaps are removed, as the frame references do; the two differ only when an agent
overlaps the ego at the step).
"""

from __future__ import annotations

import numpy as np

from metrics.aggregate import epdms
from metrics.options import PlanError, ScoringOptions, validate_plan
from metrics.pdm.planner import PdmResult
from metrics.reference import frame_world, is_logged_state, reference_drive, track_plans
from metrics.scorer import V2_METRICS, score_proposals
from metrics.world import FRAMES_V1, ScoringWorld, remove_initial_overlaps
from scenarios.scenario import Scenario

__all__ = ["best_candidate", "candidate_epdms", "is_logged_state"]


def candidate_epdms(
    scenario: Scenario,
    step: int,
    ego_state: np.ndarray,
    candidates_local: np.ndarray,
    options: ScoringOptions = ScoringOptions(),
) -> np.ndarray:
    """EPDMS without EC of each candidate plan, scored against the log from the ego's actual state.

    PDM-Closed (EP's reference) is planned and tracked once for all candidates; the candidates are
    tracked in one call and scored in one scoring call, each in its own copy of the world next
    to the reference (EP normalises a world's proposals jointly, so sharing one world would let
    the candidates normalise each other).

    Args:
        scenario: The scene as the agent drives it (for a pseudo stage 2, its synthetic scene).
        step: Log step the plans start at (past the end of the log the agents are gone and the
            lights hold their last state, as in every scorer).
        ego_state: (11,) the ego's actual rear-axle state in the world (m, rad, m/s, m/s^2).
        candidates_local: (N, 8, 3) plans (x, y in m, heading in rad) in the ego frame at
            t = 0.5 .. 4.0 s.
        options: Only the tracker constants (``lqr``) are read; the human filter never applies.

    Returns:
        (N,) float64 EPDMS in [0, 1] (NC DAC DDC TLC (5 EP + 5 TTC + 2 LK + 2 HC) / 14).

    Raises:
        ValueError: For a negative ``step``, a traffic policy in ``options`` (the rule scores
            against the log), or an ego state that is not (11,) finite values.
        PlanError: For candidates that are not (N >= 1, 8, 3) or a candidate that is not a plan.
    """
    if options.traffic is not None:
        raise ValueError("candidate_epdms scores against the logged agents; options.traffic must be None")
    if int(step) < 0:
        raise ValueError(f"{scenario.id}: candidate_epdms: step must be >= 0, found {step}")
    ego = np.asarray(ego_state, dtype=np.float64)
    if ego.shape != (11,) or not np.all(np.isfinite(ego)):
        raise ValueError(f"{scenario.id}: candidate_epdms: ego_state must be 11 finite values, found shape {ego.shape}")
    plans = _checked_candidates(candidates_local)
    step, logged = int(step), is_logged_state(scenario, int(step), ego)
    # PDM-Closed sees the logged agents at ``step`` (frame 0), as the metric cache's references do.
    reference = reference_drive(scenario, step, ego, scenario.tracks.window(step, 1), options)
    tracked = track_plans(plans, np.broadcast_to(ego, (len(plans), 11)), options, logged=logged)
    columns = _scored(scenario, step, ego, reference, tracked, logged)
    return np.asarray(epdms(columns | {"ec": None}), dtype=np.float64)


def best_candidate(scores: np.ndarray) -> int:
    """Index of the highest of (N,) scores, ties to the lowest index.

    Raises:
        ValueError: For no scores or a non-finite one.
    """
    values = np.asarray(scores, dtype=np.float64)
    if values.ndim != 1 or values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError(f"best_candidate: expected (N >= 1,) finite scores, found {values!r}")
    return int(np.argmax(values))  # argmax returns the first maximum


def _checked_candidates(candidates_local: object) -> np.ndarray:
    """(N, 8, 3) float64 candidates, each checked as a plan (named by its index)."""
    array = np.asarray(candidates_local, dtype=np.float64)
    if array.ndim != 3 or array.shape[0] == 0:
        raise PlanError(f"candidates: expected shape (N >= 1, 8, 3), found {array.shape}")
    return np.stack([validate_plan(plan, f"candidate {i}") for i, plan in enumerate(array)])


def _scored(
    scenario: Scenario,
    step: int,
    ego: np.ndarray,
    reference: tuple[PdmResult, np.ndarray],
    tracked: np.ndarray,
    logged: bool,
) -> dict[str, np.ndarray]:
    """Column name -> (N,) raw v2 sub-scores of the tracked candidates, one scoring call.

    World n holds the reference (proposal n) and candidate n (proposal N + n): the log-replay
    world of :func:`metrics.reference.traffic_frames` (50 frames, agents overlapping the ego at
    t0 dropped), PDM-Closed's view of the map, the lights from ``step``. HC reads the logged
    history only from a logged start: away from the log, the log's past is not the ego's past.
    """
    plan, reference_states = reference
    n = len(tracked)
    frames = remove_initial_overlaps(scenario.tracks.window(step, FRAMES_V1), ego)
    one = frame_world(scenario, step, frames, plan, "log" if logged else None)
    world = ScoringWorld.stack([one] * n).with_proposals(np.tile(np.arange(n), 2))
    states = np.concatenate([np.repeat(reference_states[None], n, axis=0), tracked])
    results, _ = score_proposals(states, world, V2_METRICS)
    return {name: np.asarray(results[name].value[n:], dtype=np.float64) for name in V2_METRICS}
