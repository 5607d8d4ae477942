"""The scoring entry points: frames in batches, NAVSIM's one- and two-stage pseudo-simulation, closed-loop stages.

- :func:`score_frames` scores the plans of several frames of one scene in one tracking and one
  scoring call (NAVSIM's ``pdm_score`` per frame): PDM-Closed's reference and the human filter's
  pass come from the frame's :class:`~metrics.reference.FrameReference` (cached, see
  :mod:`metrics.cache`); with log replay only the agent is scored, its EP normalised against the
  cached reference; with reactive traffic the reference is scored next to the agent, in the
  agent's world. :func:`score_frame` is the one-frame case.
- :func:`protocol_frames` lists the frames a protocol needs plans for; :func:`score_one_stage`
  (navtest's protocol) and :func:`score_two_stage` (navhard's) combine their scores exactly as
  NAVSIM v2.2's ``run_pdm_score_one_stage.py`` and ``run_pdm_score.py``.
- :func:`score_stage` scores an executed closed-loop stage (already driven, not tracked).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence

import numpy as np

from metrics.aggregate import (
    TwoStageAggregate,
    epdms,
    human_filter,
    pdms,
    stage2_weights,
    two_stage,
)
from metrics.cache import references_for
from metrics.comfort import EC_OVERLAP_SHIFT, extended_comfort
from metrics.options import PlanError, ScoringOptions, validate_plan
from metrics.protocols import PROTOCOLS, FrameSpec, one_stage_frames, protocol_frames, two_stage_frames
from metrics.reference import (
    STAGE1,
    FrameReference,
    frame_world,
    is_logged_state,
    logged_human_stage,
    reference_drive,
    reference_plan,
    track_plans,
    traffic_frames,
)
from metrics.scorer import ALL_METRICS, V1_METRICS, V2_METRICS, score_proposals
from metrics.world import ScoringWorld, map_layers, red_lights
from scenarios.geometry import to_world
from scenarios.kinematics import (
    LqrParameters,
    interpolate_plan,
    lqr_parameters,
    simulate_reference,
    tracking_start_state,
)
from scenarios.logs import Tracks
from scenarios.scenario import Scenario

__all__ = [
    "PROTOCOLS",
    "DrivenStage",
    "FrameScore",
    "FrameSpec",
    "OneStageScore",
    "PlanError",
    "ScoringOptions",
    "StageScore",
    "TwoStageScore",
    "one_stage_frames",
    "plan_pair_ec",
    "protocol_frames",
    "reference_plan",
    "score_frame",
    "score_frames",
    "score_one_stage",
    "score_pseudo",
    "score_stage",
    "score_stages",
    "score_two_stage",
    "simulate_from",
    "two_stage_frames",
    "validate_plan",
]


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


def _column(results, name: str, row: int) -> float:
    return float(results[name].value[row])


def score_frames(
    specs: Sequence[FrameSpec],
    plans: Sequence[np.ndarray],
    options: ScoringOptions = ScoringOptions(),
    references: Sequence[FrameReference] | None = None,
) -> list[FrameScore]:
    """Score one plan per frame, all frames (of one scene or several) in one tracking and one scoring call.

    Args:
        specs: The frames.
        plans: One (8, 3) plan per frame, ego frame at t0, already validated.
        options: Filter, traffic policy, tracker, cache.
        references: The frames' references (default: from the cache, built if missing).
    """
    if references is None:
        references = references_for(specs, options)
    egos = np.array([ref.ego_state for ref in references])
    agents = track_plans(np.asarray(plans, dtype=np.float64), egos, options)
    frames = traffic_frames([spec.scenario for spec in specs], [ref.start for ref in references], agents, options)
    worlds = [
        frame_world(spec.scenario, ref.start, agents_k, ref.pdm, "log")
        for spec, ref, agents_k in zip(specs, references, frames, strict=True)
    ]
    world, w = ScoringWorld.stack(worlds), len(worlds)
    if options.reactive:  # the reference is judged among agents reacting to the agent, as in NAVSIM
        states = np.concatenate([np.array([ref.reference_states for ref in references]), agents])
        world, first = world.with_proposals(np.tile(np.arange(w), 2)), w
    else:
        floors = np.array([ref.floors() for ref in references])
        world, first = world.with_proposals(np.arange(w), floors[:, 0], floors[:, 1]), 0
        states = agents
    results, _ = score_proposals(states, world, ALL_METRICS)
    return [
        _frame_score(spec, ref, np.asarray(plan, dtype=np.float64), agents[i], results, first + i, i, options)
        for i, (spec, ref, plan) in enumerate(zip(specs, references, plans, strict=True))
    ]


def _frame_score(spec, ref: FrameReference, plan, states, results, row: int, ref_row: int, options) -> FrameScore:
    raw = {name: _column(results, name, row) for name in V2_METRICS}
    outcome = human_filter(raw, ref.human, options.human_filter)
    v1 = {name: _column(results, name, row) for name in ("nc", "dac", *V1_METRICS)}  # v1 has no filter
    reference, reference_raw = _reference_columns(ref, results, row, ref_row, options)
    details = _details(results, row) | {"ep.reference_raw_progress_m": reference_raw}
    return FrameScore(
        scene_id=spec.scenario.id,
        start_index=ref.start,
        subscores=outcome.columns,
        v1=v1,
        raw=raw,
        human=ref.human,
        filtered=outcome.changed,
        epdms=float(epdms(outcome.scored | {"ec": None})),
        pdms=float(pdms(v1)),
        plan=plan,
        states=states,
        reference_states=ref.reference_states,
        reference=reference,
        first_steps={name: int(results[name].first_step[row]) for name in ALL_METRICS},
        details=details,
        filter_mode=options.human_filter,
    )


def _reference_columns(ref: FrameReference, results, row: int, ref_row: int, options) -> tuple[dict[str, float], float]:
    """PDM-Closed's v2 columns in the agent's frame (its EP normalised jointly) and its raw progress."""
    if options.reactive:
        columns = {name: _column(results, name, ref_row) for name in V2_METRICS}
        return columns, float(results["ep"].detail["raw_progress_m"][ref_row])
    norm = float(results["ep"].detail["normaliser_m"][row])
    ep = min(max(ref.raw_progress / norm, 0.0), 1.0) if norm > 5.0 else 1.0
    return dict(ref.alone) | {"ep": ep}, ref.raw_progress


def _details(results, row: int) -> dict[str, float]:
    """The agent's per-metric debug values (colliding track, raw progress, EP's normaliser, ...)."""
    out = {}
    for name, result in results.items():
        for key, values in result.detail.items():
            if np.ndim(values) == 1:
                out[f"{name}.{key}"] = float(values[row])
    return out


def score_frame(
    scenario: Scenario,
    plan: object,
    *,
    start: int | None = None,
    options: ScoringOptions = ScoringOptions(),
    reference: FrameReference | None = None,
) -> FrameScore:
    """Score one plan from ``start`` (default: the scene's current time).

    Raises:
        PlanError: For a bad plan, before anything is simulated.
    """
    plan = validate_plan(plan)
    if start is not None and start != scenario.current_index:
        scenario = dataclasses.replace(scenario, current_index=start)
    spec = FrameSpec(f"frame@{scenario.current_index}", scenario)
    return score_frames([spec], [plan], options, None if reference is None else [reference])[0]


def _checked_plans(scenario: Scenario, specs: list[FrameSpec], plans: Mapping[str, object]) -> list[np.ndarray]:
    """Every frame's plan, validated; a missing or bad plan raises :class:`PlanError` naming the frame."""
    missing = [spec.key for spec in specs if spec.key not in plans]
    if missing:
        raise PlanError(f"{scenario.id}: no plan for frame(s) {', '.join(missing)}")
    return [validate_plan(plans[spec.key], f"plan[{spec.key}]") for spec in specs]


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
    return score_pseudo_batch([scenario], [plans], "two-stage", options)[0]  # type: ignore[return-value]


def _two_stage_score(scenario: Scenario, specs: list[FrameSpec], frames: dict[str, FrameScore]) -> TwoStageScore:
    """NAVSIM's two-stage aggregation of a scene's scored frames."""
    k = len(scenario.variants)
    scores = _pair_ec(frames, k)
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
    return score_pseudo_batch([scenario], [plans], "one-stage", options)[0]  # type: ignore[return-value]


def _one_stage_score(scenario: Scenario, specs: list[FrameSpec], frames: dict[str, FrameScore]) -> OneStageScore:
    scores = _pair_ec(frames, 0)
    orig = scores["orig"]
    return OneStageScore(scores, orig.epdms, dict(orig.subscores), orig.pdms)


def score_pseudo(
    scenario: Scenario, plans: Mapping[str, object], protocol: str, options: ScoringOptions = ScoringOptions()
) -> OneStageScore | TwoStageScore:
    """Score a scene's plans under a protocol (``one-stage`` or ``two-stage``)."""
    return score_pseudo_batch([scenario], [plans], protocol, options)[0]


def score_pseudo_batch(
    scenarios: Sequence[Scenario],
    plans: Sequence[Mapping[str, object]],
    protocol: str,
    options: ScoringOptions = ScoringOptions(),
) -> list[OneStageScore | TwoStageScore]:
    """Score several scenes' plans under a protocol: every frame of every scene in one scoring call.

    Raises:
        PlanError: For a missing or bad plan, naming the scene and frame (before anything is scored).
        ValueError: For an unknown protocol, or a two-stage scene without stage-2 variants.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, found {protocol!r}")
    specs = [protocol_frames(scenario, protocol) for scenario in scenarios]
    if protocol == "two-stage":
        for scenario in scenarios:
            if not scenario.variants:
                raise ValueError(f"{scenario.id}: two-stage scoring needs stage-2 variants; the scene has none")
    checked = [_checked_plans(sc, sp, p) for sc, sp, p in zip(scenarios, specs, plans, strict=True)]
    flat = score_frames([s for sp in specs for s in sp], [p for ps in checked for p in ps], options)
    aggregate = _one_stage_score if protocol == "one-stage" else _two_stage_score
    out, first = [], 0
    for scenario, scene_specs in zip(scenarios, specs, strict=True):
        frames = {spec.key: flat[first + i] for i, spec in enumerate(scene_specs)}
        out.append(aggregate(scenario, scene_specs, frames))
        first += len(scene_specs)
    return out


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


@dataclasses.dataclass(frozen=True, eq=False)
class DrivenStage:
    """A closed-loop stage as driven, ready to score.

    Attributes:
        scenario: The scene.
        start: Log step at which the stage starts.
        executed: (41, 11) the driven states, index 0 at the stage start.
        frames: The agents as they were during the stage (replayed or reactive).
        history: (14, 11) states before the stage for HC, or None.
        plan_states: Each plan of the stage tracked for 4 s from its issue state (for EC).
        human: Whether to apply the filter against the logged human (stage 1 of an original scene).
        replan_steps: Ticks between consecutive plans (EC compares plans this far apart).
    """

    scenario: Scenario
    start: int
    executed: np.ndarray
    frames: Tracks
    history: np.ndarray | None
    plan_states: list[np.ndarray]
    human: bool
    replan_steps: int = EC_OVERLAP_SHIFT


def score_stages(stages: Sequence[DrivenStage], options: ScoringOptions = ScoringOptions()) -> list[StageScore]:
    """Score closed-loop stages (of any scenes) on the states the ego actually drove, in one call.

    A stage from the scene's logged start (stage 1) takes PDM-Closed from the cached reference of
    that frame; a stage from where the ego really was (stage 2) plans it there. Each stage's
    reference and drive are scored side by side in the stage's world.
    """
    references = [_stage_reference(stage, options) for stage in stages]
    worlds = []
    for stage, (plan, _, _) in zip(stages, references, strict=True):
        layers = map_layers(stage.scenario.roadmap, stage.scenario.route)
        red = red_lights(stage.scenario, layers, stage.start, stage.frames.num_steps)
        worlds.append(ScoringWorld.single(layers, plan.context.view, stage.frames, red, stage.history))
    n = len(stages)
    world = ScoringWorld.stack(worlds).with_proposals(np.tile(np.arange(n), 2))
    states = np.concatenate([np.array([r[1] for r in references]), np.array([s.executed for s in stages])])
    results, _ = score_proposals(states, world, ALL_METRICS)
    return [
        _stage_score(stage, ref_states, human_cols, results, n + i, options)
        for i, (stage, (_, ref_states, human_cols)) in enumerate(zip(stages, references, strict=True))
    ]


def _stage_score(stage: DrivenStage, ref_states, human_cols, results, row: int, options) -> StageScore:
    raw = {name: _column(results, name, row) for name in V2_METRICS}
    outcome = human_filter(raw, human_cols, options.human_filter)
    ec = plan_pair_ec(stage.plan_states, stage.replan_steps)
    columns = outcome.columns | {"ec": ec} if ec is not None else dict(outcome.columns)
    v1 = {name: _column(results, name, row) for name in ("nc", "dac", *V1_METRICS)}
    return StageScore(
        subscores=columns,
        raw=raw,
        human=human_cols,
        filtered=outcome.changed,
        epdms=float(epdms(outcome.scored | {"ec": ec})),
        pdms=float(pdms(v1)),
        v1=v1,
        reference_states=ref_states,
        first_steps={name: int(results[name].first_step[row]) for name in ALL_METRICS},
    )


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
    """Score one closed-loop stage (see :class:`DrivenStage` and :func:`score_stages`)."""
    executed = np.asarray(executed, dtype=np.float64)
    stage = DrivenStage(scenario, start, executed, frames, history, plan_states, human, replan_steps)
    return score_stages([stage], options)[0]


def _stage_reference(stage: DrivenStage, options: ScoringOptions):
    """(PDM-Closed's plan, it re-simulated from the stage start, the logged human's stage columns or None).

    A stage from the logged start takes all three from the cached reference of that frame.
    """
    scenario, start, ego = stage.scenario, stage.start, stage.executed[0]
    if stage.human and start == scenario.current_index and is_logged_state(scenario, start, ego):
        (cached,) = references_for([FrameSpec(STAGE1, scenario)], options)
        return cached.pdm, cached.reference_states, cached.human
    plan, states = reference_drive(scenario, start, ego, stage.frames, options)
    return plan, states, (logged_human_stage(scenario, start, plan, options) if stage.human else None)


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
