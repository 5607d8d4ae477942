"""The scoring entry points: one frame, NAVSIM's one- and two-stage pseudo-simulation, closed-loop stages.

- :func:`score_frame` scores one plan from one start (NAVSIM's ``pdm_score``): it tracks the
  plan, runs the traffic policy, scores agent and PDM-Closed jointly (for EP), and applies the
  false-positive filter against the logged human on original scenes.
- :func:`protocol_frames` lists the frames a protocol needs plans for; :func:`score_one_stage`
  (navtest's protocol) and :func:`score_two_stage` (navhard's) combine their scores exactly as
  NAVSIM v2.2's ``run_pdm_score_one_stage.py`` and ``run_pdm_score.py``.
- :func:`score_stage` scores an executed closed-loop stage (already driven, not tracked).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping

import numpy as np

from metrics.aggregate import (
    FilterOutcome,
    TwoStageAggregate,
    epdms,
    human_filter,
    pdms,
    stage2_weights,
    two_stage,
)
from metrics.comfort import EC_OVERLAP_SHIFT, extended_comfort
from metrics.pdm.planner import PdmResult, pdm_closed
from metrics.scorer import ALL_METRICS, V1_METRICS, V2_METRICS, score_proposals
from metrics.traffic import TrafficPolicy
from metrics.world import (
    FRAMES_V1,
    ScoringWorld,
    red_lights,
    remove_initial_overlaps,
    scoring_world,
)
from scenarios.geometry import to_world
from scenarios.kinematics import (
    VELOCITY_FITS,
    LqrParameters,
    interpolate_plan,
    lqr_parameters,
    simulate_plans,
    simulate_reference,
    tracking_start_state,
)
from scenarios.logs import Tracks
from scenarios.scenario import Scenario
from scenarios.types import PLAN_POSES, LightState, SceneKind

MAX_PLAN_EXTENT = 300.0  # m from the ego in 4 s (75 m/s): beyond this a plan is nonsense
MAX_HEADING = 4.0 * np.pi


class PlanError(ValueError):
    """A plan cannot be scored; raised before any simulation."""


def validate_plan(plan: object, name: str = "plan") -> np.ndarray:
    """Check a plan and return it as a (8, 3) float64 array.

    Raises:
        PlanError: Naming what is wrong (type, shape, NaN/inf, absurd magnitudes).
    """
    try:
        array = np.asarray(plan, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise PlanError(f"{name}: expected an (8, 3) array of numbers, found {type(plan).__name__} ({err})") from None
    if array.shape != (PLAN_POSES, 3):
        raise PlanError(
            f"{name}: expected shape ({PLAN_POSES}, 3) (x, y, heading at t = 0.5 .. 4 s), found {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(array))[0])
        raise PlanError(f"{name}: expected finite values, found {array[bad]} at pose {bad[0]}, column {bad[1]}")
    extent = float(np.max(np.hypot(array[:, 0], array[:, 1])))
    if extent > MAX_PLAN_EXTENT:
        raise PlanError(
            f"{name}: a pose lies {extent:.0f} m from the ego; at most {MAX_PLAN_EXTENT:.0f} m is plausible in 4 s"
        )
    if np.max(np.abs(array[:, 2])) > MAX_HEADING:
        raise PlanError(f"{name}: heading {np.max(np.abs(array[:, 2])):.1f} rad is out of range (|heading| <= 4 pi)")
    return array


@dataclasses.dataclass(frozen=True)
class ScoringOptions:
    """Choices a scoring call makes.

    Attributes:
        human_filter: ``post_fix`` (default), ``pre_fix`` or ``off`` (NAVSIM_SCORING.md 4.3).
        traffic: Traffic policy; None replays the log (overlaps at t = 0 removed).
        lqr: ``navsim`` (default: the velocity-fit matrix NAVSIM v2.2 really builds) or
            ``corrected`` (the textbook jerk penalty); see NAVSIM_SCORING.md section 10.
    """

    human_filter: str = "post_fix"
    traffic: TrafficPolicy | None = None
    lqr: str = "navsim"

    def __post_init__(self) -> None:
        if self.lqr not in VELOCITY_FITS:
            raise ValueError(f"ScoringOptions.lqr: expected one of {VELOCITY_FITS}, found {self.lqr!r}")

    @property
    def lqr_params(self) -> LqrParameters:
        """The tracker constants these options choose."""
        return lqr_parameters(self.lqr)


@dataclasses.dataclass(frozen=True)
class FrameScore:
    """A plan scored from one start.

    Attributes:
        scene_id: Scene (or synthetic variant) id.
        start_index: Step the plan starts at.
        subscores: v2 columns after the human filter: nc, dac, ddc, tlc, ep, ttc, lk, hc and,
            once paired with the previous frame, ec.
        v1: v1 columns: nc, dac, ep_v1, ttc_v1, c (never filtered: v1 has no human filter).
        raw: Agent columns before the filter.
        human: The logged human's columns (original scenes), else None.
        filtered: Columns the filter changed.
        epdms: Frame EPDMS (denominator 14 until EC is known).
        pdms: Frame PDMS (v1).
        plan: (8, 3) the plan, ego frame.
        states: (41, 11) simulated agent states.
        reference_states: (41, 11) PDM-Closed's simulated states (EP's reference).
        reference: PDM-Closed's own v2 columns in the same world (its EP normalised jointly).
        first_steps: Metric -> first violating step (-1 if none).
        details: Extra debug values (colliding track, raw progress, ...).
    """

    scene_id: str
    start_index: int
    subscores: dict[str, float]
    v1: dict[str, float]
    raw: dict[str, float]
    human: dict[str, float] | None
    filtered: tuple[str, ...]
    epdms: float
    pdms: float
    plan: np.ndarray
    states: np.ndarray
    reference_states: np.ndarray
    reference: dict[str, float]
    first_steps: dict[str, int]
    details: dict[str, float]
    filter_mode: str = "post_fix"

    def with_ec(self, ec: float) -> FrameScore:
        """The same frame with EC known (EPDMS over 16)."""
        subscores = dict(self.subscores) | {"ec": float(ec)}
        scored = dict(self.raw) | {"ec": float(ec)} if self.filter_mode == "pre_fix" else subscores
        return dataclasses.replace(self, subscores=subscores, epdms=float(epdms(scored)))


def _columns(results, index: int, names) -> dict[str, float]:
    return {name: float(results[name].value[index]) for name in names}


def _traffic_frames(scenario: Scenario, start: int, states: np.ndarray, options: ScoringOptions) -> Tracks | None:
    if options.traffic is None:
        return None
    return options.traffic(scenario, start, states)


def reference_plan(
    scenario: Scenario, start: int, ego_state: np.ndarray, frames: Tracks, options: ScoringOptions
) -> PdmResult:
    """PDM-Closed from ``ego_state`` at log step ``start`` among the objects of frame 0 of ``frames``.

    It depends on the frame, not on the agent: NAVSIM computes it once, in the metric cache.
    """
    step = min(start, scenario.num_steps - 1)

    def is_red(group: int) -> bool:
        return scenario.lights.state_of(group, step) == LightState.RED

    return pdm_closed(scenario.roadmap, scenario.route, ego_state, frames, is_red, lqr=options.lqr_params)


def _reference_states(reference: PdmResult, ego_state: np.ndarray, options: ScoringOptions) -> np.ndarray:
    """(41, 11) PDM-Closed's output re-simulated from the true ego state, as the scorer does."""
    return simulate_reference(reference.reference_poses[None], tracking_start_state(ego_state), options.lqr_params)[0]


def score_frame(
    scenario: Scenario,
    plan: object,
    *,
    start: int | None = None,
    options: ScoringOptions = ScoringOptions(),
    reference: PdmResult | None = None,
) -> FrameScore:
    """Score one plan from ``start`` (default: the scene's current time).

    Args:
        scenario: The scene (original or synthetic).
        plan: (8, 3) poses in the ego frame at t = 0.5 .. 4 s.
        start: Log step the plan starts at.
        options: Filter, traffic policy, tracker.
        reference: PDM-Closed at this frame, if already computed (it does not depend on the plan).

    Raises:
        PlanError: For a bad plan, before anything is simulated.
    """
    plan = validate_plan(plan)
    start = scenario.current_index if start is None else start
    logged = scenario.ego.states[start]
    if reference is None:
        reference = reference_plan(scenario, start, logged, scenario.tracks.window(start, 1), options)
    agent_states = simulate_plans(plan[None], logged, params=options.lqr_params)
    frames = _traffic_frames(scenario, start, agent_states[0], options)
    world = scoring_world(scenario, start, frames=frames, layers=reference.context.layers)
    states = np.concatenate([_reference_states(reference, logged, options)[None], agent_states])
    results, _ = score_proposals(states, world, ALL_METRICS)
    raw = _columns(results, 1, V2_METRICS)
    human = _human_columns(scenario, start, options, reference) if scenario.kind is SceneKind.ORIGINAL else None
    outcome = human_filter(raw, human, options.human_filter)
    return _frame(scenario.id, start, plan, states, results, raw, human, outcome, options.human_filter)


def _frame(scene_id, start, plan, states, results, raw, human, outcome: FilterOutcome, mode) -> FrameScore:
    v1 = _columns(results, 1, ("nc", "dac", *V1_METRICS))  # NAVSIM v1 has no human filter
    return FrameScore(
        scene_id=scene_id,
        start_index=start,
        subscores=outcome.columns,
        v1=v1,
        raw=raw,
        human=human,
        filtered=outcome.changed,
        epdms=float(epdms(outcome.scored | {"ec": None})),
        pdms=float(pdms(v1)),
        plan=plan,
        states=states[1],
        reference_states=states[0],
        reference=_columns(results, 0, V2_METRICS),
        first_steps={name: int(results[name].first_step[1]) for name in ALL_METRICS},
        details=_details(results),
        filter_mode=mode,
    )


def _details(results) -> dict[str, float]:
    """The agent's per-metric debug values, and PDM-Closed's raw progress (``ep.reference_raw_progress_m``)."""
    out = {}
    for name, result in results.items():
        for key, values in result.detail.items():
            if np.ndim(values) == 1:
                out[f"{name}.{key}"] = float(values[1])
    out["ep.reference_raw_progress_m"] = float(results["ep"].detail["raw_progress_m"][0])
    return out


def _human_columns(
    scenario: Scenario, start: int, options: ScoringOptions, reference: PdmResult
) -> dict[str, float] | None:
    """The logged human's v2 columns: its own tracking, traffic rollout, scored alone, no history."""
    anchored = scenario if start == scenario.current_index else scenario.reanchored(start)
    human_plan = anchored.human_future_poses
    if human_plan is None:
        return None
    states = simulate_plans(human_plan[None], scenario.ego.states[start], params=options.lqr_params)
    frames = _traffic_frames(scenario, start, states[0], options)
    world = scoring_world(scenario, start, frames=frames, history=None, layers=reference.context.layers)
    results, _ = score_proposals(states, world, V2_METRICS)
    return _columns(results, 0, V2_METRICS)


# ---- two-stage pseudo-simulation ----------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FrameSpec:
    """A frame a two-stage scene needs a plan for.

    Attributes:
        key: ``orig``, ``prev``, ``s2/<k>`` or ``s2/<k>/prev``.
        scenario: The scene as the agent sees it at that frame (synthetic for stage 2).
    """

    key: str
    scenario: Scenario


PROTOCOLS = ("one-stage", "two-stage")
"""NAVSIM's pseudo-simulation protocols: ``run_pdm_score_one_stage.py`` and ``run_pdm_score.py``."""


def one_stage_frames(scenario: Scenario) -> list[FrameSpec]:
    """The frame at t0 and its EC companion at t0 - 0.5 s."""
    return [FrameSpec("orig", scenario), FrameSpec("prev", scenario.reanchored(scenario.current_index - 5))]


def protocol_frames(scenario: Scenario, protocol: str) -> list[FrameSpec]:
    """The frames a protocol needs plans for.

    Raises:
        ValueError: For an unknown protocol.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, found {protocol!r}")
    return one_stage_frames(scenario) if protocol == "one-stage" else two_stage_frames(scenario)


def two_stage_frames(scenario: Scenario) -> list[FrameSpec]:
    """Stage 1 at t0 and t0 - 0.5 s, then every stage-2 variant and its previous frame."""
    frames = one_stage_frames(scenario)
    for k in range(len(scenario.variants)):
        frames.append(FrameSpec(f"s2/{k}", scenario.stage2_scenario(k)))
        frames.append(FrameSpec(f"s2/{k}/prev", scenario.stage2_scenario(k, previous=True)))
    return frames


@dataclasses.dataclass(frozen=True)
class TwoStageScore:
    """A scene scored NAVSIM-v2 style.

    Attributes:
        frames: Frame key -> its score (EC included).
        epdms: Aggregates of the frame EPDMS values.
        stage_one: Mean sub-scores of the two stage-1 frames.
        stage_two: Weighted mean sub-scores of the stage-2 groups.
        pdms: PDMS of the t0 frame (v1 is one-stage).
    """

    frames: dict[str, FrameScore]
    epdms: TwoStageAggregate
    stage_one: dict[str, float]
    stage_two: dict[str, float]
    pdms: float


def score_two_stage(
    scenario: Scenario, plans: Mapping[str, object], options: ScoringOptions = ScoringOptions()
) -> TwoStageScore:
    """Score a scene from the plans of every frame of :func:`two_stage_frames`.

    Stage-2 weights use the distance from each stage-1 plan's *planned* end point to the
    stage-2 starts (sigma^2 = 0.1 m^2); "now" variants pair with t0, "prev" ones with t0 - 0.5 s.
    """
    specs = two_stage_frames(scenario)
    scores = _score_frames(scenario, specs, plans, options)
    scores = _pair_ec(scores, len(scenario.variants))
    k = len(scenario.variants)
    if k == 0:
        raise ValueError(f"{scenario.id}: two-stage scoring needs stage-2 variants; the scene has none")
    now_starts = np.array([scenario.variants[j].ego_state[:2] for j in range(k)])
    prev_starts = np.array([specs[3 + 2 * j].scenario.current_ego_state[:2] for j in range(k)])
    w_now = stage2_weights(_plan_end(scores["orig"], scenario.ego.states[scenario.current_index]), now_starts)
    w_prev = stage2_weights(_plan_end(scores["prev"], scenario.ego.states[scenario.current_index - 5]), prev_starts)
    s2_now = np.array([scores[f"s2/{j}"].epdms for j in range(k)])
    s2_prev = np.array([scores[f"s2/{j}/prev"].epdms for j in range(k)])
    aggregate = two_stage(scores["orig"].epdms, scores["prev"].epdms, s2_now, s2_prev, w_now, w_prev)
    names = (*V2_METRICS, "ec")
    stage_one = {n: (scores["orig"].subscores[n] + scores["prev"].subscores[n]) / 2 for n in names}
    stage_two = {
        n: 0.5 * float(np.dot(w_now, [scores[f"s2/{j}"].subscores[n] for j in range(k)]))
        + 0.5 * float(np.dot(w_prev, [scores[f"s2/{j}/prev"].subscores[n] for j in range(k)]))
        for n in names
    }
    return TwoStageScore(scores, aggregate, stage_one, stage_two, scores["orig"].pdms)


@dataclasses.dataclass(frozen=True)
class OneStageScore:
    """A scene scored as NAVSIM's one-stage protocol scores a token (navtest).

    Attributes:
        frames: ``orig`` and ``prev``, EC included (prev is only the EC companion).
        epdms: EPDMS of the t0 frame, EC from the t0 - 0.5 s pair (denominator 16).
        subscores: The t0 frame's sub-scores.
        pdms: PDMS of the t0 frame.
    """

    frames: dict[str, FrameScore]
    epdms: float
    subscores: dict[str, float]
    pdms: float


def score_one_stage(
    scenario: Scenario, plans: Mapping[str, object], options: ScoringOptions = ScoringOptions()
) -> OneStageScore:
    """Score a scene from the plans of :func:`one_stage_frames` (``run_pdm_score_one_stage.py``)."""
    scores = _score_frames(scenario, one_stage_frames(scenario), plans, options)
    scores = _pair_ec(scores, 0)
    orig = scores["orig"]
    return OneStageScore(scores, orig.epdms, dict(orig.subscores), orig.pdms)


def score_pseudo(
    scenario: Scenario, plans: Mapping[str, object], protocol: str, options: ScoringOptions = ScoringOptions()
) -> OneStageScore | TwoStageScore:
    """Score a scene's plans under a protocol (``one-stage`` or ``two-stage``)."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, found {protocol!r}")
    return (score_one_stage if protocol == "one-stage" else score_two_stage)(scenario, plans, options)


def _score_frames(
    scenario: Scenario, specs: list[FrameSpec], plans: Mapping[str, object], options: ScoringOptions
) -> dict[str, FrameScore]:
    """Every frame's plan scored; a missing or bad plan raises :class:`PlanError` naming the frame."""
    missing = [spec.key for spec in specs if spec.key not in plans]
    if missing:
        raise PlanError(f"{scenario.id}: no plan for frame(s) {', '.join(missing)}")
    return {
        spec.key: score_frame(spec.scenario, validate_plan(plans[spec.key], f"plan[{spec.key}]"), options=options)
        for spec in specs
    }


def _plan_end(frame: FrameScore, logged: np.ndarray) -> np.ndarray:
    return to_world(frame.plan[-1], logged[:3])[:2]


def _pair_ec(scores: dict[str, FrameScore], k: int) -> dict[str, FrameScore]:
    pairs = [("orig", "prev")] + [(f"s2/{j}", f"s2/{j}/prev") for j in range(k)]
    for now, prev in pairs:
        ec = float(extended_comfort(scores[now].states[None], scores[prev].states[None]).value[0])
        scores[now], scores[prev] = scores[now].with_ec(ec), scores[prev].with_ec(ec)
    return scores


# ---- closed loop --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class StageScore:
    """One executed closed-loop stage.

    Attributes:
        subscores: v2 columns on the executed trajectory (after the filter), with EC the mean
            over consecutive plan pairs.
        raw: Columns before the filter.
        human: The human's columns over the same stage (stage 1 of an original scene).
        filtered: Columns the filter changed.
        epdms: Stage EPDMS.
        pdms: Stage PDMS (v1 columns on the executed trajectory).
        v1: v1 columns.
        reference_states: (41, 11) PDM-Closed from the stage start (EP's reference).
        first_steps: First violating step per metric.
    """

    subscores: dict[str, float]
    raw: dict[str, float]
    human: dict[str, float] | None
    filtered: tuple[str, ...]
    epdms: float
    pdms: float
    v1: dict[str, float]
    reference_states: np.ndarray
    first_steps: dict[str, int]


def plan_pair_ec(plan_states: list[np.ndarray], replan_steps: int = EC_OVERLAP_SHIFT) -> float | None:
    """Mean EC over consecutive plans, each tracked for 4 s from where it was issued.

    Args:
        plan_states: (41, 11) per plan, in issue order.
        replan_steps: Ticks between consecutive plans (NAVSIM's pair is 0.5 s apart, 5 ticks);
            the overlap compared is shifted by exactly that.

    Returns None when fewer than two plans exist (EC then drops out of EPDMS).
    """
    if len(plan_states) < 2:
        return None
    pairs = itertools.pairwise(plan_states)
    values = [extended_comfort(cur[None], prev[None], shift=replan_steps).value[0] for prev, cur in pairs]
    return float(np.mean(values))


def score_stage(
    scenario: Scenario,
    start: int,
    executed: np.ndarray,
    frames: Tracks,
    *,
    history: np.ndarray | None,
    plan_states: list[np.ndarray],
    human: bool,
    options: ScoringOptions = ScoringOptions(),
    replan_steps: int = EC_OVERLAP_SHIFT,
) -> StageScore:
    """Score a closed-loop stage on the states the ego actually drove.

    Args:
        scenario: The scene.
        start: Log step at which the stage starts.
        executed: (41, 11) the driven states, index 0 at the stage start.
        frames: The agents as they were during the stage (replayed or reactive).
        history: (14, 11) states before the stage for HC, or None.
        plan_states: Each plan of the stage tracked from its issue state (for EC).
        human: Whether to apply the filter against the logged human (stage 1 of an original scene).
        replan_steps: Ticks between consecutive plans (EC compares plans this far apart).
    """
    executed = np.asarray(executed, dtype=np.float64)
    reference = reference_plan(scenario, start, executed[0], frames, options)
    layers = reference.context.layers
    world = ScoringWorld(layers, frames, red_lights(scenario, layers, start, frames.num_steps), executed[0], history)
    reference_states = _reference_states(reference, executed[0], options)
    states = np.concatenate([reference_states[None], executed[None]])
    results, _ = score_proposals(states, world, ALL_METRICS)
    raw = _columns(results, 1, V2_METRICS)
    human_cols = _logged_human_stage(scenario, start, options, reference) if human else None
    outcome = human_filter(raw, human_cols, options.human_filter)
    ec = plan_pair_ec(plan_states, replan_steps)
    columns = outcome.columns | {"ec": ec} if ec is not None else dict(outcome.columns)
    scored = (outcome.scored | {"ec": ec}) if ec is not None else outcome.scored | {"ec": None}
    v1 = _columns(results, 1, ("nc", "dac", *V1_METRICS))
    return StageScore(
        subscores=columns,
        raw=raw,
        human=human_cols,
        filtered=outcome.changed,
        epdms=float(epdms(scored)),
        pdms=float(pdms(v1)),
        v1=v1,
        reference_states=reference_states,
        first_steps={name: int(results[name].first_step[1]) for name in ALL_METRICS},
    )


def _logged_human_stage(
    scenario: Scenario, start: int, options: ScoringOptions, reference: PdmResult
) -> dict[str, float] | None:
    """The logged drive over the stage, scored as driven (no tracking), alone, without history."""
    if start + 40 >= scenario.num_steps or not scenario.ego.valid[start : start + 41].all():
        return None
    states = scenario.ego.states[start : start + 41][None]
    frames = remove_initial_overlaps(scenario.tracks.window(start, FRAMES_V1), states[0, 0])
    world = scoring_world(scenario, start, frames=frames, history=None, layers=reference.context.layers)
    results, _ = score_proposals(states, world, V2_METRICS)
    return _columns(results, 0, V2_METRICS)


def simulate_from(
    state: np.ndarray,
    plan: np.ndarray,
    *,
    logged_start: bool = False,
    steps: int | None = None,
    params: LqrParameters | None = None,
) -> np.ndarray:
    """(41, 11) a plan tracked for 4 s from ``state``.

    Args:
        state: (11,) the state the plan starts from.
        plan: (8, 3) plan in that state's ego frame.
        logged_start: Zero steering and yaw rates first, as NAVSIM does for logged states. In
            closed loop the ego's true steering carries over from one plan to the next.
        steps: Track only the first ``steps`` steps (what a replanning interval executes).
        params: Tracker constants (default: NAVSIM's).
    """
    start = tracking_start_state(state) if logged_start else np.asarray(state, dtype=np.float64)
    reference = interpolate_plan(plan[None], start[None])
    return simulate_reference(reference, start, params or lqr_parameters("navsim"), steps=steps)[0]
