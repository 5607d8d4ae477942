"""The environment's stateless core: ``reset``, ``step``, ``observe`` and ``score``.

``reset(scenario, config) -> state``, ``step(state, plan) -> (state, info)``,
``observe(state) -> Observation`` and ``score(state) -> StageScore``.

A :class:`SimState` holds the log (the scenario) and the simulated ego and agent trajectories
side by side, with valid masks, as Waymax's ``SimulatorState``. Reactive traffic is a
simulation whose handle lives in the state and moves forward with it (the traffic of states
stepped together moves in one call), so a state can be stepped once: stepping an older state
raises :class:`StaleStateError` instead of silently continuing from the wrong traffic.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from agents.types import EgoStatus, Observation, Privileged
from metis_eval.env.config import EnvConfig
from metis_eval.env.errors import EpisodeFinishedError, StaleStateError
from metis_eval.sensors.bev import BevRaster, agent_boxes
from metis_eval.sensors.camera import AGENT_HEIGHT, AGENT_RGB, LIGHT_RGB, Box3D, FrontCamera
from metrics.collisions import no_at_fault_collision
from metrics.ego_area import compute_ego_area
from metrics.map_metrics import drivable_area_compliance, traffic_light_compliance
from metrics.registry import MetricInput
from metrics.scoring import (
    DrivenStage,
    ScoringOptions,
    StageScore,
    score_frame,
    score_stages,
    simulate_from,
    validate_plan,
)
from metrics.world import (
    FRAMES_V1,
    ScoringWorld,
    ego_history,
    map_layers,
    red_lights,
    route_view,
)
from scenarios.commands import command_at
from scenarios.geometry import to_local
from scenarios.kinematics import interpolate_plan, lqr_parameters, simulate_reference, tracking_start_state
from scenarios.logs import Tracks
from scenarios.scenario import Scenario, instruction_for
from scenarios.types import SIM_DT, STAGE_STEPS, AgentType, LightState, SceneKind

if TYPE_CHECKING:  # imported on use: reactive traffic imports highway-env (1-3 s), see _start_traffic
    from scenarios.navsim_idm import NavsimIdmTraffic
    from scenarios.reactive import ReactiveTraffic

HISTORY_OFFSETS = (-15, -10, -5, 0)  # steps: NAVSIM's four history frames at 2 Hz, the last one now


@dataclasses.dataclass(frozen=True, eq=False)
class PlanRecord:
    """A plan the agent issued.

    Attributes:
        step: Log step it was issued at.
        poses: (8, 3) the plan in the ego frame.
        issued_from: (11,) the state it was issued from.
        logged_start: Whether tracking starts NAVSIM-style (steering zeroed).
        info: What the agent attached.
        lqr: The tracker's velocity fit it was executed with.
    """

    step: int
    poses: np.ndarray
    issued_from: np.ndarray
    logged_start: bool
    info: dict
    lqr: str = "navsim"

    @functools.cached_property
    def states(self) -> np.ndarray:
        """(41, 11) the plan tracked for 4 s from where it was issued (for EC and recordings)."""
        params = lqr_parameters(self.lqr)
        return simulate_from(self.issued_from, self.poses, logged_start=self.logged_start, params=params)


@dataclasses.dataclass(frozen=True, eq=False)
class SimState:
    """The world during one stage.

    Attributes:
        scenario: The log (original or synthetic stage-2 scene).
        config: Mode, traffic, sensors.
        start: Log step the stage starts at.
        step: Current log step.
        ego: (41, 11) simulated ego states from ``start``; rows beyond ``step - start`` are 0.
        ego_valid: (41,) bool.
        agents: Agent states from ``start`` (rows follow ``scenario.tracks``), a one-step ``Tracks`` per step.
        plans: Plans issued so far.
        history: (14, 11) ego states before the stage, for HC (None if unknown).
        traffic: The reactive simulation (``ReactiveTraffic`` or ``NavsimIdmTraffic``; None for log
            replay); it must be at ``step``.
        expert_log: The original scene's logged ego drive (privileged baselines follow it).
        stage: 1 or 2.
        done: Whether the stage has ended.
    """

    scenario: Scenario
    config: EnvConfig
    start: int
    step: int
    ego: np.ndarray
    ego_valid: np.ndarray
    agents: tuple[Tracks, ...]
    plans: tuple[PlanRecord, ...] = ()
    history: np.ndarray | None = None
    traffic: ReactiveTraffic | NavsimIdmTraffic | None = None
    stage: int = 1
    expert_log: np.ndarray | None = None
    done: bool = False

    @property
    def ego_state(self) -> np.ndarray:
        """(11,) the ego now."""
        return self.ego[self.step - self.start]

    @property
    def executed(self) -> np.ndarray:
        """(n, 11) ego states driven so far (start .. now)."""
        return self.ego[: self.step - self.start + 1]

    @property
    def time_s(self) -> float:
        """Scene time now (0 at the scene's current index)."""
        return (self.step - self.scenario.current_index) * SIM_DT


@dataclasses.dataclass(frozen=True)
class StepInfo:
    """What one step did.

    Attributes:
        reward: The configured reward of the plan.
        subscores: The plan's sub-scores when scored one-shot from where it was issued.
        events: Events on the driven ticks: ``collision`` (at fault), ``contact`` (any overlap),
            ``offroad`` and ``red_light``.
        terminated: A pseudo-mode plan was executed (its one decision), or a configured event
            ended a closed-loop stage early.
        truncated: A closed-loop stage reached its 4 s end.
    """

    reward: float
    subscores: dict[str, float]
    events: dict[str, Any]
    terminated: bool
    truncated: bool


def reset(
    scenario: Scenario,
    config: EnvConfig = EnvConfig(),
    *,
    start: int | None = None,
    stage: int = 1,
    initial_ego: np.ndarray | None = None,
    initial_agents: Tracks | None = None,
    history: np.ndarray | str | None = "log",
    expert_log: np.ndarray | None = None,
) -> SimState:
    """A new stage of ``scenario`` from log step ``start`` (default: the scene's current index).

    Args:
        initial_ego: (11,) ego state to start from (default: the log's at ``start``).
        initial_agents: Agent states to start from (default: the log's); reactive traffic
            continues from them.
        history: ``"log"`` (the logged past), None, or (14, 11) states (e.g. the driven stage 1).
        expert_log: The original scene's logged drive (default: this scenario's own log).
    """
    start = scenario.current_index if start is None else start
    ego = np.zeros((STAGE_STEPS + 1, 11))
    ego[0] = scenario.ego.states[start] if initial_ego is None else initial_ego
    valid = np.zeros(STAGE_STEPS + 1, dtype=bool)
    valid[0] = True
    agents = initial_agents if initial_agents is not None else scenario.tracks.at(start)
    traffic = _start_traffic(config.traffic, scenario, start, ego[0], agents)
    past = ego_history(scenario, start) if isinstance(history, str) else history
    log = scenario.ego.states if expert_log is None else expert_log
    return SimState(scenario, config, start, start, ego, valid, (agents,), (), past, traffic, stage, log)


def _start_traffic(mode: str, scenario: Scenario, start: int, ego: np.ndarray, agents: Tracks):
    """The traffic simulation of a mode from ``start`` (None: the log replays).

    The simulations are imported here, on first use: they import highway-env (with matplotlib
    and pandas, 1-3 s), which a process that never steps reactive traffic (a run's driver, a
    report, a replay) should not pay; a run's workers preload it.
    """
    if mode == "reactive":
        from scenarios.reactive import ReactiveTraffic

        return ReactiveTraffic(scenario, start, agents)
    if mode == "navsim-idm":
        from scenarios.navsim_idm import NavsimIdmTraffic

        return NavsimIdmTraffic(scenario, start, ego, agents)
    return None


def _advance_agents(states: Sequence[SimState], egos: Sequence[np.ndarray]) -> list[Tracks]:
    """Every state's agents one step later, its ego at ``egos`` now: the log, or its traffic's tick.

    The reactive traffic of all the states moves in one call (one fleet of drivers).
    """
    for state in states:
        if state.traffic is not None and state.traffic.step_index != state.step:
            raise StaleStateError(
                f"this state is at step {state.step} but its reactive traffic has moved on to step "
                f"{state.traffic.step_index}: a state can be stepped once"
            )
    out: list[Tracks | None] = [None] * len(states)
    fleet = [i for i, state in enumerate(states) if _is_fleet(state.traffic)]
    for i, snapshot in zip(fleet, _tick_all([states[i].traffic for i in fleet], [egos[i] for i in fleet]), strict=True):
        out[i] = snapshot
    for i, (state, ego) in enumerate(zip(states, egos, strict=True)):
        if state.traffic is None:
            out[i] = state.scenario.tracks.at(state.step + 1)
        elif i not in fleet:
            out[i] = state.traffic.tick(ego)
    return out  # type: ignore[return-value]


def _is_fleet(traffic: object) -> bool:
    """Whether ``traffic`` is this project's reactive drivers (which tick together, in one fleet)."""
    if traffic is None:
        return False
    from scenarios.reactive import ReactiveTraffic  # imported already: someone made ``traffic``

    return isinstance(traffic, ReactiveTraffic)


def _tick_all(fleet: list, egos: list[np.ndarray]) -> list[Tracks]:
    """:func:`scenarios.reactive.tick_all`, imported on use (see :func:`_start_traffic`)."""
    if not fleet:
        return []
    from scenarios.reactive import tick_all

    return tick_all(fleet, egos)


def step(state: SimState, plan: object, info: dict | None = None) -> tuple[SimState, StepInfo]:
    """Execute a plan: track it for the replanning interval (closed loop) or 4 s (pseudo).

    Raises:
        PlanError: For a bad plan (before anything moves).
        EpisodeFinishedError: If the stage has already ended.
    """
    return step_batch([state], [plan], [info])[0]


def step_batch(
    states: Sequence[SimState], plans: Sequence[object], infos: Sequence[dict | None] | None = None
) -> list[tuple[SimState, StepInfo]]:
    """Execute one plan per state, the states side by side: one tracking call, one event check.

    Raises:
        PlanError: For a bad plan (before anything moves).
        EpisodeFinishedError: If a stage has already ended.
    """
    for state in states:
        if state.done:
            raise EpisodeFinishedError("the stage has ended; reset before stepping again")
    poses = [validate_plan(plan) for plan in plans]
    infos = list(infos) if infos is not None else [None] * len(states)
    tracked, logged = _track(states, poses)
    moved = _drive(states, poses, tracked, logged, infos)
    checked = [i for i, state in enumerate(states) if state.config.events]
    found = detect_events_batch([moved[i] for i in checked], [states[i].step for i in checked])
    events = dict(zip(checked, found, strict=True))
    return [
        _finish(state, new, plan, events.get(i, {}))
        for i, (state, new, plan) in enumerate(zip(states, moved, poses, strict=True))
    ]


def _ticks(state: SimState) -> int:
    if state.config.mode == "pseudo":
        return STAGE_STEPS
    return min(state.config.replan_steps, state.start + STAGE_STEPS - state.step)


def _track(states: Sequence[SimState], poses: Sequence[np.ndarray]) -> tuple[list[np.ndarray], list[bool]]:
    """Every state's plan tracked for its ticks: one LQR call per velocity-fit kind."""
    # NAVSIM zeroes steering of a logged start; in closed loop the true state carries on.
    logged = [s.config.mode == "pseudo" or (s.step == s.start and not s.plans and s.stage == 1) for s in states]
    starts = np.array(
        [tracking_start_state(s.ego_state) if lg else s.ego_state for s, lg in zip(states, logged, strict=True)]
    )
    out: list[np.ndarray | None] = [None] * len(states)
    for lqr in sorted({s.config.lqr for s in states}):
        rows = [i for i, s in enumerate(states) if s.config.lqr == lqr]
        reference = interpolate_plan(np.array([poses[i] for i in rows]), starts[rows])
        steps = max(_ticks(states[i]) for i in rows)
        tracked = simulate_reference(reference, starts[rows], lqr_parameters(lqr), steps=steps)
        for j, i in enumerate(rows):
            out[i] = tracked[j]
    return out, logged  # type: ignore[return-value]


def _drive(
    states: Sequence[SimState], poses: Sequence[np.ndarray], tracked: list[np.ndarray], logged: list[bool], infos
) -> list[SimState]:
    """The states after their plans' ticks, in lockstep: the tracked egos, the agents moved with them."""
    ticks = [_ticks(state) for state in states]
    egos = [state.ego.copy() for state in states]
    valid = [state.ego_valid.copy() for state in states]
    agents = [list(state.agents) for state in states]
    current = list(states)
    for k in range(1, max(ticks) + 1):
        live = [i for i, n in enumerate(ticks) if n >= k]
        now = [egos[i][current[i].step - states[i].start] for i in live]
        for i, snapshot in zip(live, _advance_agents([current[i] for i in live], now), strict=True):
            row = current[i].step - states[i].start + 1
            egos[i][row], valid[i][row] = tracked[i][k], True
            agents[i].append(snapshot)
            current[i] = dataclasses.replace(current[i], step=current[i].step + 1)
    out = []
    for i, state in enumerate(states):
        record = PlanRecord(
            state.step, poses[i], state.ego_state.copy(), logged[i], dict(infos[i] or {}), state.config.lqr
        )
        out.append(
            dataclasses.replace(
                current[i], ego=egos[i], ego_valid=valid[i], agents=tuple(agents[i]), plans=(*state.plans, record)
            )
        )
    return out


def _finish(state: SimState, new: SimState, poses: np.ndarray, events: dict) -> tuple[SimState, StepInfo]:
    reward, subscores = plan_reward(state, new, poses)
    pseudo = state.config.mode == "pseudo"
    finished = new.step >= new.start + STAGE_STEPS
    # A pseudo-mode episode is one decision: executing it completes the task (terminated), while
    # a closed-loop stage that runs to its end is cut by time (truncated).
    truncated = finished and not pseudo
    terminated = (finished and pseudo) or (not finished and any(events.get(name) for name in state.config.terminate_on))
    new = dataclasses.replace(new, done=finished or terminated)
    return new, StepInfo(reward, subscores, events, terminated, truncated)


def agent_frames(state: SimState, num_frames: int = FRAMES_V1) -> Tracks:
    """The agents of the stage so far as scorer frames (frames after now hold the last state)."""
    snaps = list(state.agents) + [state.agents[-1]] * (num_frames - len(state.agents))
    return Tracks.concat(snaps[:num_frames])


def detect_events(state: SimState, since: int) -> dict[str, Any]:
    """Collisions, leaving the road and red lights on the ticks after step ``since``."""
    return detect_events_batch([state], [since])[0]


def detect_events_batch(states: Sequence[SimState], since: Sequence[int]) -> list[dict[str, Any]]:
    """:func:`detect_events` for several stages (of any scenes) in one scoring call."""
    if not states:
        return []
    length = max(len(s.executed) for s in states)
    executed = np.array(
        [np.concatenate([s.executed, np.repeat(s.executed[-1:], length - len(s.executed), 0)]) for s in states]
    )
    worlds = []
    for state in states:
        frames = agent_frames(state)
        layers = map_layers(state.scenario.roadmap, state.scenario.route)
        red = red_lights(state.scenario, layers, state.start, frames.num_steps)
        worlds.append(
            ScoringWorld.single(layers, route_view(state.scenario.roadmap, state.scenario.route), frames, red, None)
        )
    world = ScoringWorld.stack(worlds).with_proposals(np.arange(len(states)))
    inputs = MetricInput(executed, world, compute_ego_area(executed, world), {})
    nc, dac, tlc = no_at_fault_collision(inputs), drivable_area_compliance(inputs), traffic_light_compliance(inputs)
    out = []
    for i, (state, step) in enumerate(zip(states, since, strict=True)):
        first, last = step - state.start + 1, len(state.executed) - 1  # rows past ``last`` only repeat it

        def new_at(result, i=i, first=first, last=last) -> bool:
            return bool(result.value[i] < 1.0 and first <= result.first_step[i] <= last)

        out.append(
            {
                "collision": new_at(nc),
                "collision_track": int(nc.detail["track_id"][i]) if new_at(nc) else -1,
                "offroad": new_at(dac),
                "red_light": new_at(tlc),
            }
        )
    return out


def plan_reward(before: SimState, after: SimState, poses: np.ndarray) -> tuple[float, dict[str, float]]:
    """The configured reward of a plan and its one-shot sub-scores (from where it was issued).

    ``epdms`` (default) scores the plan as NAVSIM would from the state it was issued in, against
    the log (log traffic) or the agents then moving at constant velocity (reactive); ``progress``
    is the metres gained along the route during the step; ``none`` skips scoring.
    """
    kind = before.config.reward
    if kind == "none":
        return 0.0, {}
    if kind == "progress":
        import shapely

        line = route_view(before.scenario.roadmap, before.scenario.route).centerlines[0]
        start, end = shapely.points([before.ego_state[:2], after.ego_state[:2]])
        return float(line.project(end) - line.project(start)), {}
    frame = score_frame(
        _anchored(before),
        poses,
        start=before.step,
        # A one-shot diagnostic from wherever the ego happens to be: nothing worth caching.
        options=ScoringOptions(human_filter="off", traffic=_cv_policy(before), lqr=before.config.lqr, cache=False),
    )
    return frame.epdms, frame.subscores


def _anchored(state: SimState) -> Scenario:
    """The scenario with the ego's actual state written at the current step (for one-shot scoring)."""
    states = state.scenario.ego.states.copy()
    valid = state.scenario.ego.valid.copy()
    states[state.step] = state.ego_state
    valid[state.step] = True
    ego = dataclasses.replace(state.scenario.ego, states=states, valid=valid)
    return dataclasses.replace(state.scenario, ego=ego)


def _cv_policy(state: SimState):
    # The config, not the live traffic handle, decides: a recording re-scored without the
    # simulation must pick the same policy.
    if state.config.traffic == "log":
        return None

    def policy(scenarios, starts, ego_states):
        from metrics.world import constant_velocity_frames

        return [constant_velocity_frames(state.agents[-1], FRAMES_V1)] * len(scenarios)

    return policy


def score(state: SimState, options: ScoringOptions = ScoringOptions()) -> StageScore:
    """The stage's scores on what the ego drove (closed loop).

    Raises:
        ValueError: If the stage has not been driven to its end.
    """
    return score_batch([state], options)[0]


def score_batch(states: Sequence[SimState], options: ScoringOptions = ScoringOptions()) -> list[StageScore]:
    """The stages' scores (of any scenes) in one call; every plan's 4 s track in one call too.

    Raises:
        ValueError: If a stage has not been driven to its end.
    """
    for state in states:
        if state.step < state.start + STAGE_STEPS:
            raise ValueError(f"stage not finished: at step {state.step - state.start} of {STAGE_STEPS}")
    track_plan_records([p for state in states for p in state.plans])
    return score_stages([driven_stage(state) for state in states], options)


def driven_stage(state: SimState, executed: np.ndarray | None = None, human: bool | None = None) -> DrivenStage:
    """A stage as the scorer takes it (``executed`` defaults to the stage's 41 driven states)."""
    if human is None:
        human = (
            state.stage == 1
            and state.scenario.kind is SceneKind.ORIGINAL
            and state.start == state.scenario.current_index
        )
    return DrivenStage(
        state.scenario,
        state.start,
        state.ego if executed is None else executed,
        agent_frames(state),
        state.history,
        [p.states for p in state.plans],
        human,
        state.config.replan_steps,
    )


def track_plan_records(records: Sequence[PlanRecord]) -> None:
    """Fill the 4 s tracks of plans that do not have one yet, in one call per velocity fit."""
    todo = [r for r in records if "states" not in r.__dict__]
    for lqr in sorted({r.lqr for r in todo}):
        rows = [r for r in todo if r.lqr == lqr]
        starts = np.array([tracking_start_state(r.issued_from) if r.logged_start else r.issued_from for r in rows])
        reference = interpolate_plan(np.array([r.poses for r in rows]), starts)
        tracked = simulate_reference(reference, starts, lqr_parameters(lqr))
        for record, states in zip(rows, tracked, strict=True):
            record.__dict__["states"] = states  # the cached_property's slot: the same value it would compute


# ---- observations ----------------------------------------------------------------------


class Sensors:
    """Camera and BEV renderers for one scenario (their map textures are cached)."""

    def __init__(self, scenario: Scenario, config: EnvConfig) -> None:
        self.camera = FrontCamera(scenario.roadmap, config.camera) if config.camera is not None else None
        self.bev = (
            BevRaster(scenario.roadmap, scenario.route.centerline, config.bev) if config.bev is not None else None
        )


def observe(state: SimState, sensors: Sensors | None = None, *, privileged: bool = False) -> Observation:
    """The observation at the current step."""
    ego = state.ego_state
    command = int(command_at(state.scenario.roadmap, state.scenario.route, ego[:2]))
    snapshot = state.agents[-1]
    camera = bev = None
    if sensors is not None and sensors.camera is not None:
        camera = sensors.camera.render(ego, world_boxes(state, snapshot))
    if sensors is not None and sensors.bev is not None:
        bev = sensors.bev.render(ego, _agent_corners(state, snapshot), _red_rings(state))
    truth = None
    if privileged:
        truth = Privileged(state.scenario, state.step, ego.copy(), snapshot, state.expert_log)
    return Observation(
        camera=camera,
        bev=bev,
        ego_status=EgoStatus(velocity=ego[[3, 4]].copy(), acceleration=ego[[5, 6]].copy(), command=command),
        history=ego_pose_history(state),
        instruction=instruction_for(command),
        time_s=state.time_s,
        scene_id=state.scenario.id,
        privileged=truth,
    )


def ego_pose_history(state: SimState) -> np.ndarray:
    """(4, 3) ego poses at -1.5, -1.0, -0.5 and 0 s in the current ego frame.

    Before the stage's start the poses come from the stage's history (the driven stage 1 when
    stage 2 continues a closed-loop drive, else the log), and from the log beyond it.
    """
    poses = []
    for offset in HISTORY_OFFSETS:
        k = state.step + offset
        before = k - (state.start + HISTORY_OFFSETS[0])  # the history holds steps start-15 .. start-2
        if k >= state.start:
            poses.append(state.ego[k - state.start, :3])
        elif state.history is not None and 0 <= before < len(state.history):
            poses.append(state.history[before, :3])
        elif k >= 0 and state.scenario.ego.valid[k]:
            poses.append(state.scenario.ego.states[k, :3])
        else:
            poses.append(state.ego[0, :3])
    return to_local(np.array(poses), state.ego_state[:3])


def _agent_corners(state: SimState, snapshot: Tracks) -> np.ndarray:
    rows = np.flatnonzero(snapshot.valid[:, 0])
    now = snapshot.x[rows, 0], snapshot.y[rows, 0], snapshot.heading[rows, 0]
    return agent_boxes(*now, snapshot.length[rows], snapshot.width[rows])


def _red_rings(state: SimState) -> list[np.ndarray]:
    step = min(state.step, state.scenario.num_steps - 1)
    rings = []
    blocks = set(state.scenario.route.roadblock_ids)
    for lane in state.scenario.roadmap.lanes:
        signalled = lane.is_intersection and lane.light_group >= 0 and lane.roadblock_id in blocks
        if signalled and state.scenario.lights.state_of(lane.light_group, step) == LightState.RED:
            rings.append(lane.polygon_coords)
    return rings


def world_boxes(state: SimState, snapshot: Tracks) -> list[Box3D]:
    """Agents and traffic lights as 3-D boxes for the camera."""
    return scene_boxes(state.scenario, state.step, snapshot)


def scene_boxes(scenario: Scenario, step: int, snapshot: Tracks) -> list[Box3D]:
    """Agents at ``snapshot`` and the traffic lights of log step ``step`` as 3-D boxes."""
    t = scenario.tracks
    boxes = []
    for row in np.flatnonzero(snapshot.valid[:, 0]):
        kind = AgentType(int(t.agent_type[row]))
        height = AGENT_HEIGHT[kind] if t.length[row] < 7.0 else 3.2
        boxes.append(
            Box3D(
                float(snapshot.x[row, 0]),
                float(snapshot.y[row, 0]),
                float(snapshot.heading[row, 0]),
                float(t.length[row]),
                float(t.width[row]),
                height,
                AGENT_RGB[kind],
            )
        )
    step = min(step, scenario.num_steps - 1)
    for line in scenario.roadmap.stop_lines:
        right = line.points[1]
        direction = line.points[1] - line.points[0]
        outward = right + 0.6 * direction / max(np.linalg.norm(direction), 1e-6)
        color = LIGHT_RGB[scenario.lights.state_of(line.light_group, step)]
        boxes.append(Box3D(float(outward[0]), float(outward[1]), 0.0, 0.15, 0.15, 2.6, (60, 60, 60)))
        boxes.append(Box3D(float(outward[0]), float(outward[1]), 0.0, 0.45, 0.45, 0.9, color, z0=2.6))
    return boxes
