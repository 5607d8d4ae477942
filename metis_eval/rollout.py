"""Rollouts: run an agent on scenes in a mode and return typed per-stage and per-scene results.

- ``pseudo`` (NAVSIM v2): the agent plans once at each two-stage frame (t0 and t0 - 0.5 s,
  then every stage-2 variant and its previous frame); plans are tracked for 4 s and scored with
  NAVSIM's two-stage aggregation.
- ``closed-loop``: the agent replans every 0.5 s; stage 1 drives 4 s from the logged start,
  stage 2 continues 4 s from where the ego really is, with reactive traffic; each stage is
  scored on what was driven and the scene score is stage 1 x stage 2.

Scenes run in lockstep batches so the agent sees one ``act_batch`` call per step. The loop only
publishes events; recording, logging and progress are subscribers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
import traceback
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from agents.base import Agent
from agents.types import Observation, Trajectory
from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from metis_eval.sensors.bev import BevConfig
from metis_eval.sensors.camera import CameraConfig
from metrics.aggregate import closed_loop_scene
from metrics.scoring import (
    PROTOCOLS,
    FrameScore,
    OneStageScore,
    PlanError,
    ScoringOptions,
    StageScore,
    TwoStageScore,
    protocol_frames,
    score_pseudo,
)
from scenarios.scenario import Scenario
from scenarios.types import STAGE_STEPS

OUTCOMES = ("scored", "agent_error", "timeout", "data_error", "sim_error")
HEADLINE = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")


@dataclasses.dataclass(frozen=True)
class RolloutOptions:
    """How scenes are driven and scored.

    Attributes:
        mode: ``pseudo`` or ``closed-loop``.
        traffic: ``log``, ``navsim-idm`` (NAVSIM's reactive IDM) or ``reactive`` (this
            project's drivers). Closed-loop stage 2 always reacts: it continues a reactive
            stage 1's traffic, or starts ``reactive`` after a log-replay stage 1.
        protocol: Pseudo mode's NAVSIM protocol: ``two-stage`` (navhard's ``run_pdm_score.py``)
            or ``one-stage`` (navtest's ``run_pdm_score_one_stage.py``). Closed loop always
            drives two stages.
        human_filter: ``post_fix``, ``pre_fix`` or ``off``.
        lqr: The tracker's velocity fit: ``navsim`` (as NAVSIM runs) or ``corrected``.
        camera: Camera settings for agents that ask for images.
        bev: BEV settings for agents that ask for a raster.
        batch_size: Scenes stepped in lockstep (one ``act_batch`` per step).
        step_scores: Also score every closed-loop plan one-shot from where it was issued (the
            per-step sub-scores and reward recordings then show). Diagnostics only: no scene or
            stage score reads them, so they are off by default and can be computed afterwards
            from a recording (``metis-eval replay FILE --step-scores``).
        step_timeout: Seconds one planning call may take; past it the scenes of that call end
            with outcome ``timeout`` (None: no limit). Enforced with SIGALRM, so only in the main
            thread, and a call stuck inside C code is interrupted when it returns to Python.
    """

    mode: str = "closed-loop"
    traffic: str = "log"
    protocol: str = "two-stage"
    human_filter: str = "post_fix"
    lqr: str = "navsim"
    camera: CameraConfig = CameraConfig()
    bev: BevConfig = BevConfig()
    batch_size: int = 1
    step_scores: bool = False
    step_timeout: float | None = None

    def __post_init__(self) -> None:
        EnvConfig(mode=self.mode, traffic=self.traffic, lqr=self.lqr)  # validates them
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"RolloutOptions.protocol: expected one of {PROTOCOLS}, found {self.protocol!r}")
        if self.mode == "closed-loop" and self.protocol != "two-stage":
            raise ValueError("RolloutOptions.protocol: closed loop always drives two stages; use protocol='two-stage'")
        if self.batch_size < 1:
            raise ValueError(f"RolloutOptions.batch_size: expected >= 1, found {self.batch_size}")

    @property
    def scoring(self) -> ScoringOptions:
        """Scoring options for the metrics package."""
        return ScoringOptions.for_traffic(self.traffic, human_filter=self.human_filter, lqr=self.lqr)


@dataclasses.dataclass(frozen=True)
class StageResult:
    """One stage of a scene.

    Attributes:
        stage: 1 or 2.
        epdms: Stage EPDMS.
        pdms: Stage PDMS.
        subscores: Stage sub-scores (after the filter).
    """

    stage: int
    epdms: float
    pdms: float
    subscores: dict[str, float]


@dataclasses.dataclass(frozen=True)
class SceneResult:
    """A scene's typed outcome and scores. Anything but ``scored`` counts as 0 everywhere.

    Attributes:
        scene_id: Scene id.
        scenario_type: Its type tag.
        mode: ``pseudo`` or ``closed-loop``.
        traffic: The traffic mode.
        protocol: ``one-stage`` or ``two-stage``.
        outcome: One of ``OUTCOMES``.
        error: What went wrong (empty when scored).
        epdms: Scene EPDMS (pseudo: the t0 frame's for one-stage, the combined score for
            two-stage; closed loop: stage 1 x stage 2).
        pdms: Scene PDMS (v1, stage 1 at t0 in pseudo mode; stage-1 PDMS in closed loop).
        subscores: Headline sub-scores (stage 1).
        stages: Per-stage results.
        wall_s: Seconds spent on the scene.
        detail: The full scoring object (``TwoStageScore`` or the two ``StageScore``).
    """

    scene_id: str
    scenario_type: str
    mode: str
    traffic: str
    outcome: str
    error: str
    epdms: float
    pdms: float
    subscores: dict[str, float]
    stages: tuple[StageResult, ...]
    wall_s: float
    detail: Any = None
    protocol: str = "two-stage"

    @property
    def scored(self) -> bool:
        """Whether the scene has real scores."""
        return self.outcome == "scored"


def failed(
    scenario: Scenario | None, scene_id: str, options: RolloutOptions, outcome: str, error: str, wall_s: float = 0.0
) -> SceneResult:
    """A scene that did not score: every number is 0 and the error is kept."""
    if outcome not in OUTCOMES[1:]:
        raise ValueError(f"failed outcome must be one of {OUTCOMES[1:]}, got {outcome!r}")
    kind = scenario.scenario_type.value if scenario is not None else "unknown"
    zeros = dict.fromkeys(HEADLINE, 0.0)
    return SceneResult(
        scene_id,
        kind,
        options.mode,
        options.traffic,
        outcome,
        error,
        0.0,
        0.0,
        zeros,
        (),
        wall_s,
        None,
        options.protocol,
    )


class RolloutSubscriber(Protocol):
    """Receives the rollout's events (a recorder, a logger, a progress bar)."""

    def on_scene_start(self, scenario: Scenario, options: RolloutOptions, agent: Agent) -> None:
        """A scene begins."""

    def on_step(self, event: StepEvent) -> None:
        """The agent planned and the world moved (closed loop) or a frame was scored (pseudo)."""

    def on_scene_end(self, result: SceneResult) -> None:
        """A scene ended with its result."""


@dataclasses.dataclass(frozen=True)
class StepEvent:
    """One planning step.

    Attributes:
        scene_id: The original scene.
        stage: 1 or 2.
        key: Frame key in pseudo mode (``orig``, ``s2/0``, ...), the step index in closed loop.
        observation: What the agent saw.
        plan: What it returned.
        state: The world after the step (closed loop) or at the frame (pseudo).
        info: The step's reward, sub-scores and events (closed loop).
        frame: The frame's score (pseudo).
    """

    scene_id: str
    stage: int
    key: str
    observation: Observation
    plan: Trajectory
    state: core.SimState
    info: core.StepInfo | None = None
    frame: FrameScore | None = None


class AgentError(Exception):
    """The agent raised or returned an unusable plan."""


class StepTimeout(BaseException):
    """A planning call ran past ``RolloutOptions.step_timeout``."""


@contextlib.contextmanager
def _deadline(seconds: float | None):
    """Raise :class:`StepTimeout` in the main thread if the block runs longer than ``seconds``."""
    if not seconds or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum, frame):
        raise StepTimeout(f"the agent took longer than {seconds:g} s to plan (step timeout)")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _sensors_config(agent: Agent, options: RolloutOptions, mode: str, traffic: str) -> EnvConfig:
    return EnvConfig(
        mode=mode,
        traffic=traffic,
        lqr=options.lqr,
        camera=options.camera if "camera" in agent.sensors else None,
        bev=options.bev if "bev" in agent.sensors else None,
        reward="epdms" if mode == "closed-loop" and options.step_scores else "none",
    )


class PlanTimeout(AgentError):
    """One observation's planning ran past the step timeout."""


def _act(agent: Agent, observations: list[Observation], timeout: float | None = None) -> list[Trajectory | AgentError]:
    """Plans for a batch; if the batch call fails or times out, each observation is retried alone.

    A batch that times out is retried one observation at a time, each with the full timeout, so
    only the scenes whose own planning hangs end as ``timeout``.
    """
    try:
        with _deadline(timeout):
            return _act_unguarded(agent, observations)
    except StepTimeout as err:
        if len(observations) == 1:
            return [PlanTimeout(str(err))]
    out: list[Trajectory | AgentError] = []
    for observation in observations:
        try:
            with _deadline(timeout):
                out += _act_unguarded(agent, [observation])
        except StepTimeout as err:
            out.append(PlanTimeout(str(err)))
    return out


def _act_unguarded(agent: Agent, observations: list[Observation]) -> list[Trajectory | AgentError]:
    try:
        plans = agent.act_batch(observations)
        if len(plans) != len(observations):
            raise AgentError(f"act_batch returned {len(plans)} plans for {len(observations)} observations")
        return list(plans)
    except Exception:
        out: list[Trajectory | AgentError] = []
        for observation in observations:
            try:
                out.append(agent.act(observation))
            except Exception as err:
                out.append(AgentError(f"{type(err).__name__}: {err}"))
        return out


def _poses(plan: Trajectory | AgentError | object) -> np.ndarray:
    if isinstance(plan, AgentError):
        raise plan
    poses = getattr(plan, "poses", None)
    if poses is None:
        raise AgentError(f"the agent returned a {type(plan).__name__}, expected a Trajectory")
    return np.asarray(poses)


# ---- pseudo mode -----------------------------------------------------------------------


def _pseudo_batch(agent: Agent, scenarios: list[Scenario], options: RolloutOptions, subscribers) -> list[SceneResult]:
    config = _sensors_config(agent, options, "pseudo", options.traffic)
    results = []
    for scenario in scenarios:
        start = time.perf_counter()
        for sub in subscribers:
            sub.on_scene_start(scenario, options, agent)
        try:
            result = _pseudo_scene(agent, scenario, options, config, subscribers, start)
        except PlanTimeout as err:
            result = failed(scenario, scenario.id, options, "timeout", str(err), time.perf_counter() - start)
        except AgentError as err:
            result = failed(scenario, scenario.id, options, "agent_error", str(err), time.perf_counter() - start)
        except Exception as err:
            result = failed(scenario, scenario.id, options, "sim_error", _describe(err), time.perf_counter() - start)
        for sub in subscribers:
            sub.on_scene_end(result)
        results.append(result)
    return results


def _pseudo_scene(agent, scenario, options, config, subscribers, start) -> SceneResult:
    frames = protocol_frames(scenario, options.protocol)
    sensors = core.Sensors(scenario, config)
    states = [core.reset(f.scenario, config, expert_log=scenario.ego.states) for f in frames]
    privileged = "privileged" in agent.sensors
    plans: dict[str, np.ndarray] = {}
    observations = [core.observe(s, sensors, privileged=privileged) for s in states]
    raw: list[Trajectory | AgentError] = []
    for i in range(0, len(observations), options.batch_size):
        raw += _act(agent, observations[i : i + options.batch_size], options.step_timeout)
    trajectories = {}
    for frame, plan in zip(frames, raw, strict=True):
        plans[frame.key] = _valid_poses(plan, frame.key)
        trajectories[frame.key] = plan
    scored = score_pseudo(scenario, plans, options.protocol, options.scoring)
    for frame, state, obs in zip(frames, states, observations, strict=True):
        event = StepEvent(
            scenario.id,
            2 if frame.key.startswith("s2") else 1,
            frame.key,
            obs,
            trajectories[frame.key],
            state,
            frame=scored.frames[frame.key],
        )
        for sub in subscribers:
            sub.on_step(event)
    return pseudo_result(scenario, options, scored, time.perf_counter() - start)


def _valid_poses(plan, key: str) -> np.ndarray:
    from metrics.scoring import validate_plan

    try:
        return validate_plan(_poses(plan), f"plan[{key}]")
    except PlanError as err:
        raise AgentError(f"invalid plan: {err}") from None


def pseudo_result(
    scenario: Scenario, options: RolloutOptions, scored: TwoStageScore | OneStageScore, wall_s: float
) -> SceneResult:
    """The scene result of a pseudo-mode score (one- or two-stage)."""
    if isinstance(scored, OneStageScore):
        stages: tuple[StageResult, ...] = (StageResult(1, scored.epdms, scored.pdms, dict(scored.subscores)),)
        epdms, subscores = scored.epdms, scored.subscores
    else:
        stage_two_pdms = 0.5 * sum(
            w * scored.frames[f"s2/{j}"].pdms for j, w in enumerate(scored.epdms.weights_now)
        ) + 0.5 * sum(w * scored.frames[f"s2/{j}/prev"].pdms for j, w in enumerate(scored.epdms.weights_prev))
        stages = (
            StageResult(1, scored.epdms.stage_one, scored.pdms, scored.stage_one),
            StageResult(2, scored.epdms.stage_two, float(stage_two_pdms), scored.stage_two),
        )
        epdms, subscores = scored.epdms.combined, scored.stage_one
    return SceneResult(
        scene_id=scenario.id,
        scenario_type=scenario.scenario_type.value,
        mode="pseudo",
        traffic=options.traffic,
        outcome="scored",
        error="",
        epdms=epdms,
        pdms=scored.pdms,
        subscores={k: float(v) for k, v in subscores.items()},
        stages=stages,
        wall_s=wall_s,
        detail=scored,
        protocol=options.protocol,
    )


# ---- closed loop -----------------------------------------------------------------------


@dataclasses.dataclass
class _Live:
    scenario: Scenario
    state: core.SimState
    sensors: core.Sensors
    started: float
    stage_scores: list[StageScore] = dataclasses.field(default_factory=list)
    error: SceneResult | None = None


def _closed_loop_batch(
    agent: Agent, scenarios: list[Scenario], options: RolloutOptions, subscribers
) -> list[SceneResult]:
    config = _sensors_config(agent, options, "closed-loop", options.traffic)
    live = []
    for scenario in scenarios:
        for sub in subscribers:
            sub.on_scene_start(scenario, options, agent)
        started = time.perf_counter()
        try:
            live.append(_Live(scenario, core.reset(scenario, config), core.Sensors(scenario, config), started))
        except Exception as err:
            entry = _Live(scenario, None, None, started)  # type: ignore[arg-type]
            entry.error = failed(scenario, scenario.id, options, "sim_error", _describe(err))
            live.append(entry)
    privileged = "privileged" in agent.sensors
    for _ in range(2 * STAGE_STEPS // config.replan_steps + 2):
        active = [s for s in live if s.error is None and len(s.stage_scores) < 2]
        if not active:
            break
        observations = [core.observe(s.state, s.sensors, privileged=privileged) for s in active]
        plans = _act(agent, observations, options.step_timeout)
        ready = [
            (s, obs, plan)
            for s, obs, plan in zip(active, observations, plans, strict=True)
            if _accept(s, plan, options)
        ]
        _step_all(ready, options, subscribers)
        _end_stages([s for s, _, _ in ready if s.error is None and s.state.done], options, config)
    return [_finish(s, options, subscribers) for s in live]


def _fail(s: _Live, options: RolloutOptions, outcome: str, error: str) -> None:
    s.error = failed(s.scenario, s.scenario.id, options, outcome, error, time.perf_counter() - s.started)


def _accept(s: _Live, plan, options: RolloutOptions) -> bool:
    """Whether a scene's plan can be executed; if not, the scene ends with the agent's typed outcome."""
    try:
        _valid_poses(plan, f"{s.scenario.id}@{s.state.step}")
    except PlanTimeout as err:
        _fail(s, options, "timeout", str(err))
        return False
    except AgentError as err:
        _fail(s, options, "agent_error", str(err))
        return False
    return True


def _step_all(ready: list, options: RolloutOptions, subscribers) -> None:
    """Execute the accepted plans of a lockstep round side by side; a failing scene fails alone."""
    if not ready:
        return
    states = [s.state for s, _, _ in ready]
    poses = [np.asarray(plan.poses, dtype=np.float64) for _, _, plan in ready]
    infos = [dict(getattr(plan, "info", {}) or {}) for _, _, plan in ready]
    try:
        stepped = core.step_batch(states, poses, infos)
    except Exception:  # find which scene: step each alone, so only that one is a sim_error
        stepped = [_step_alone(s, p, i, options) for (s, _, _), p, i in zip(ready, poses, infos, strict=True)]
    for (s, obs, plan), outcome in zip(ready, stepped, strict=True):
        if outcome is None:
            continue
        state, step_info = outcome
        event = StepEvent(s.scenario.id, state.stage, str(state.step - state.start), obs, plan, state, step_info)
        for sub in subscribers:
            sub.on_step(event)
        s.state = state


def _step_alone(s: _Live, poses, info, options: RolloutOptions):
    try:
        return core.step(s.state, poses, info)
    except Exception as err:
        _fail(s, options, "sim_error", _describe(err))
        return None


def _end_stages(ended: list[_Live], options: RolloutOptions, config: EnvConfig) -> None:
    """Score the stages that ended this round (full ones in one call), then start stage 2 where due."""
    full = [s for s in ended if s.state.step >= s.state.start + STAGE_STEPS]
    try:
        scores = dict(zip(map(id, full), core.score_batch([s.state for s in full], options.scoring), strict=True))
    except Exception:  # find which scene: score each alone
        scores = {}
    for s in ended:
        try:
            if id(s) in scores:
                score = scores[id(s)]
            elif s in full:
                score = core.score(s.state, options.scoring)
            else:
                score = score_terminated(s.state, options)
            s.stage_scores.append(score)
            if len(s.stage_scores) == 1:
                s.state = _stage_two(s.state, config)
        except Exception as err:
            _fail(s, options, "sim_error", _describe(err))


def score_terminated(state: core.SimState, options: RolloutOptions | ScoringOptions) -> StageScore:
    """A stage ended early by a termination event: score what was driven, padded by standing still."""
    from metrics.scoring import score_stage

    driven = state.executed
    pad = np.repeat(driven[-1:], STAGE_STEPS + 1 - len(driven), axis=0)
    pad[:, 3:7] = 0.0
    executed = np.concatenate([driven, pad])
    return score_stage(
        state.scenario,
        state.start,
        executed,
        core.agent_frames(state),
        history=state.history,
        plan_states=[p.states for p in state.plans],
        replan_steps=state.config.replan_steps,
        human=False,
        options=options.scoring if isinstance(options, RolloutOptions) else options,
    )


def _stage_two(state: core.SimState, config: EnvConfig) -> core.SimState:
    """Stage 2 continues from where the ego is, with reactive traffic (continuing stage 1's if it reacted)."""
    driven = state.executed
    history = driven[-16:-2] if len(driven) >= 16 else None
    stage_config = dataclasses.replace(config, traffic="reactive" if config.traffic == "log" else config.traffic)
    new = core.reset(
        state.scenario,
        stage_config,
        start=state.step,
        stage=2,
        initial_ego=state.ego_state,
        initial_agents=state.agents[-1],
        history=history,
        expert_log=state.expert_log,
    )
    if state.traffic is not None:
        new = dataclasses.replace(new, traffic=state.traffic)
    return new


def _finish(s: _Live, options: RolloutOptions, subscribers) -> SceneResult:
    if s.error is None and len(s.stage_scores) < 2:
        s.error = failed(
            s.scenario, s.scenario.id, options, "sim_error", "the rollout stopped before both stages ended"
        )
    result = s.error or _closed_loop_result(s, options)
    for sub in subscribers:
        sub.on_scene_end(result)
    return result


def _closed_loop_result(s: _Live, options: RolloutOptions) -> SceneResult:
    one, two = s.stage_scores
    stages = (StageResult(1, one.epdms, one.pdms, one.subscores), StageResult(2, two.epdms, two.pdms, two.subscores))
    return SceneResult(
        scene_id=s.scenario.id,
        scenario_type=s.scenario.scenario_type.value,
        mode="closed-loop",
        traffic=options.traffic,
        outcome="scored",
        error="",
        epdms=closed_loop_scene(one.epdms, two.epdms),
        pdms=one.pdms,
        subscores={k: float(v) for k, v in one.subscores.items()},
        stages=stages,
        wall_s=time.perf_counter() - s.started,
        detail=(one, two),
    )


def _describe(err: BaseException) -> str:
    where = traceback.extract_tb(err.__traceback__)[-1] if err.__traceback__ else None
    place = f" at {where.filename.rsplit('/', 1)[-1]}:{where.lineno}" if where else ""
    return f"{type(err).__name__}: {err}{place}"


# ---- entry points ----------------------------------------------------------------------


def run_scenes(
    agent: Agent,
    scenarios: Sequence[Scenario],
    options: RolloutOptions = RolloutOptions(),
    subscribers: Sequence[RolloutSubscriber] = (),
) -> list[SceneResult]:
    """Run ``agent`` on every scene, ``options.batch_size`` scenes in lockstep."""
    results: list[SceneResult] = []
    batch = options.batch_size if options.mode == "closed-loop" else 1
    for i in range(0, len(scenarios), batch):
        group = list(scenarios[i : i + batch])
        for scenario in group:
            agent.reset(
                {
                    "scene_id": scenario.id,
                    "mode": options.mode,
                    "traffic": options.traffic,
                    "protocol": options.protocol,
                }
            )
        runner = _closed_loop_batch if options.mode == "closed-loop" else _pseudo_batch
        results += runner(agent, group, options, list(subscribers))
    return results


def rollout(
    agent: Agent,
    scenario: Scenario,
    options: RolloutOptions = RolloutOptions(),
    subscribers: Sequence[RolloutSubscriber] = (),
) -> SceneResult:
    """Run ``agent`` on one scene."""
    return run_scenes(agent, [scenario], options, subscribers)[0]
