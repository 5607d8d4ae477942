"""What a frame's scoring does not owe to the agent: NAVSIM's metric-cache entry, and the worlds.

:class:`FrameReference` holds PDM-Closed's plan and view of the map, its plan re-simulated from
the true ego state, (with log-replay traffic) its sub-scores scored alone, and the logged
human's sub-scores for the false-positive filter. :func:`build_references` makes them for all
frames of a scene at once (one tracking call, one scoring call); :mod:`metrics.cache` keeps
them on disk. :func:`frame_world` builds the world a frame's proposals are scored in.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from metrics.options import ScoringOptions
from metrics.pdm.planner import PdmResult, pdm_closed
from metrics.protocols import FrameSpec
from metrics.scorer import V2_METRICS, score_proposals
from metrics.world import (
    FRAMES_V1,
    ScoringWorld,
    ego_history,
    map_layers,
    red_lights,
    remove_initial_overlaps,
)
from scenarios.kinematics import interpolate_plan, simulate_reference, tracking_start_state
from scenarios.logs import Tracks
from scenarios.scenario import Scenario
from scenarios.types import LightState, SceneKind

STAGE1 = "stage1"
"""The frame key of a closed-loop stage 1: the t0 frame, with the logged drive as its human."""


@dataclasses.dataclass(frozen=True, eq=False)
class FrameReference:
    """One frame's agent-independent scoring data (NAVSIM's metric cache entry).

    Attributes:
        key: The frame (``orig``, ``prev``, ``s2/<k>``, ...).
        start: Log step of t0.
        ego_state: (11,) the true ego state at t0.
        pdm: PDM-Closed's plan and its view of the map.
        reference_states: (41, 11) PDM-Closed's output re-simulated from the true ego state.
        alone: The reference's v2 columns scored alone in the log-replay world (EP excluded), or
            None when traffic reacts to the agent (the reference is then scored in the agent's world).
        raw_progress: The reference's raw progress in m (log replay), else NaN.
        human: The logged human plan's v2 columns (original frames), else None.
    """

    key: str
    start: int
    ego_state: np.ndarray
    pdm: PdmResult
    reference_states: np.ndarray
    alone: dict[str, float] | None
    raw_progress: float
    human: dict[str, float] | None

    def floors(self) -> tuple[float, float]:
        """(v2, v1) EP normaliser contributions of the reference scored alone (log replay)."""
        a = self.alone
        v2 = self.raw_progress * a["nc"] * a["dac"] * a["ddc"] * a["tlc"]
        return v2, self.raw_progress * a["nc"] * a["dac"]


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


def track_plans(plans: np.ndarray, starts: np.ndarray, options: ScoringOptions, *, logged: bool = True) -> np.ndarray:
    """(P, 41, 11) plans (P, 8, 3) in the ego frames of states (P, 11), tracked in one call.

    A logged state starts with zeroed steering and yaw rates, as NAVSIM does; any other state
    (closed loop, off the log) keeps the ego's true steering.
    """
    start = tracking_start_state(starts) if logged else np.asarray(starts, dtype=np.float64)
    return simulate_reference(interpolate_plan(plans, start), start, options.lqr_params)


def is_logged_state(scenario: Scenario, step: int, ego_state: np.ndarray) -> bool:
    """Whether ``ego_state`` (11,) is exactly the scene's logged ego state at ``step``.

    A logged start is tracked with its steering and yaw rates zeroed (NAVSIM's
    ``ego_status_to_ego_state``) and judged with the logged history.
    """
    if not 0 <= step < scenario.num_steps or not scenario.ego.valid[step]:
        return False
    return bool(np.array_equal(np.asarray(ego_state, dtype=np.float64), scenario.ego.states[step]))


def reference_drive(
    scenario: Scenario, start: int, ego_state: np.ndarray, frames: Tracks, options: ScoringOptions
) -> tuple[PdmResult, np.ndarray]:
    """(PDM-Closed's plan from ``ego_state``, (41, 11) it tracked from there), EP's reference off the cache.

    The plan is tracked from the start with zeroed steering and yaw rates whether or not the ego is
    on the log, as :func:`build_references` does.
    """
    plan = reference_plan(scenario, start, ego_state, frames, options)
    states = simulate_reference(plan.reference_poses[None], tracking_start_state(ego_state), options.lqr_params)[0]
    return plan, states


def traffic_frames(
    scenarios: Sequence[Scenario], starts: Sequence[int], ego_states: np.ndarray | None, options: ScoringOptions
) -> list[Tracks]:
    """The background agents while each of ``ego_states`` (W, 41, 11) is scored: the traffic policy's, or the log.

    All W rollouts go to the policy in one call; log replay needs no ego (None).
    """
    if options.traffic is not None:
        return options.traffic(scenarios, starts, np.asarray(ego_states, dtype=np.float64))
    return [
        remove_initial_overlaps(sc.tracks.window(start, FRAMES_V1), sc.ego.states[start])
        for sc, start in zip(scenarios, starts, strict=True)
    ]


def frame_world(
    scenario: Scenario, start: int, frames: Tracks, pdm: PdmResult, history: np.ndarray | str | None
) -> ScoringWorld:
    """One frame's world: PDM-Closed's view of the map (from its plan), these agents, the lights, the ego's past.

    Args:
        history: ``"log"`` (the logged past), None (HC = 1) or (14, 11) states.
    """
    layers = map_layers(scenario.roadmap, scenario.route)
    past = ego_history(scenario, start) if isinstance(history, str) else history
    red = red_lights(scenario, layers, start, frames.num_steps)
    return ScoringWorld.single(layers, pdm.context.view, frames, red, past)


def build_references(specs: Sequence[FrameSpec], options: ScoringOptions) -> list[FrameReference]:
    """The references of a scene's frames: PDM-Closed per frame, then one tracking and one scoring call."""
    starts = [spec.scenario.current_index for spec in specs]
    egos = np.array([spec.scenario.ego.states[s] for spec, s in zip(specs, starts, strict=True)])
    plans = [
        reference_plan(spec.scenario, s, ego, spec.scenario.tracks.window(s, 1), options)
        for spec, s, ego in zip(specs, starts, egos, strict=True)
    ]
    poses = np.array([plan.reference_poses for plan in plans])
    states = simulate_reference(poses, tracking_start_state(egos), options.lqr_params)
    partial = [
        FrameReference(spec.key, s, ego, plan, ref, None, float("nan"), None)
        for spec, s, ego, plan, ref in zip(specs, starts, egos, plans, states, strict=True)
    ]
    if not options.reactive:
        partial = _scored_alone(specs, partial, options)
    partial = _with_humans(specs, partial, options)
    # A closed-loop stage 1 compares the agent's drive with the logged drive as it was driven.
    return [
        dataclasses.replace(ref, human=logged_human_stage(spec.scenario, ref.start, ref.pdm, options))
        if spec.key == STAGE1
        else ref
        for spec, ref in zip(specs, partial, strict=True)
    ]


def _scored_alone(
    specs: Sequence[FrameSpec], references: list[FrameReference], options: ScoringOptions
) -> list[FrameReference]:
    """The references scored alone in their log-replay worlds (history from the log), one call."""
    scenes, starts = [spec.scenario for spec in specs], [ref.start for ref in references]
    worlds = [
        frame_world(spec.scenario, ref.start, frames, ref.pdm, "log")
        for spec, ref, frames in zip(specs, references, traffic_frames(scenes, starts, None, options), strict=True)
    ]
    world = ScoringWorld.stack(worlds).with_proposals(np.arange(len(worlds)))
    results, _ = score_proposals(np.array([r.reference_states for r in references]), world, V2_METRICS)
    raw = results["ep"].detail["raw_progress_m"]
    out = []
    for i, ref in enumerate(references):
        alone = {name: float(results[name].value[i]) for name in V2_METRICS if name != "ep"}
        out.append(dataclasses.replace(ref, alone=alone, raw_progress=float(raw[i])))
    return out


def _with_humans(
    specs: Sequence[FrameSpec], references: list[FrameReference], options: ScoringOptions
) -> list[FrameReference]:
    """The logged human's columns on original frames: tracked, its own traffic, scored alone, no history."""
    rows = [i for i, spec in enumerate(specs) if spec.scenario.kind is SceneKind.ORIGINAL and spec.key != STAGE1]
    plans = {i: specs[i].scenario.human_future_poses for i in rows}
    rows = [i for i in rows if plans[i] is not None]
    if not rows:
        return references
    states = track_plans(np.array([plans[i] for i in rows]), np.array([references[i].ego_state for i in rows]), options)
    scenes, starts = [specs[i].scenario for i in rows], [references[i].start for i in rows]
    worlds = [
        frame_world(scene, start, frames, references[i].pdm, None)
        for i, scene, start, frames in zip(
            rows, scenes, starts, traffic_frames(scenes, starts, states, options), strict=True
        )
    ]
    world = ScoringWorld.stack(worlds).with_proposals(np.arange(len(worlds)))
    results, _ = score_proposals(states, world, V2_METRICS)
    out = list(references)
    for j, i in enumerate(rows):
        out[i] = dataclasses.replace(out[i], human={name: float(results[name].value[j]) for name in V2_METRICS})
    return out


def logged_human_stage(scenario: Scenario, start: int, plan, options: ScoringOptions) -> dict[str, float] | None:
    """The logged drive over the stage, scored as driven (no tracking), alone, without history."""
    if start + 40 >= scenario.num_steps or not scenario.ego.valid[start : start + 41].all():
        return None
    states = scenario.ego.states[start : start + 41]
    frames = remove_initial_overlaps(scenario.tracks.window(start, FRAMES_V1), states[0])
    layers = map_layers(scenario.roadmap, scenario.route)
    world = ScoringWorld.single(layers, plan.context.view, frames, red_lights(scenario, layers, start, FRAMES_V1), None)
    results, _ = score_proposals(states[None], world, V2_METRICS)
    return {name: float(results[name].value[0]) for name in V2_METRICS}
