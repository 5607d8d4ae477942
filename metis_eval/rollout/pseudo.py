"""Pseudo mode: the agent plans once per protocol frame; a batch of scenes is scored in one call."""

from __future__ import annotations

import dataclasses
import time

from agents.base import Agent
from agents.types import Observation, Trajectory
from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from metis_eval.rollout.acting import AgentError, PlanTimeout, act, sensors_config, valid_poses
from metis_eval.rollout.results import RolloutOptions, SceneResult, StageResult, StepEvent, describe, failed
from metrics.scoring import FrameSpec, OneStageScore, TwoStageScore, protocol_frames, score_pseudo_batch
from scenarios.scenario import Scenario


@dataclasses.dataclass
class _Scene:
    """A scene's frames in flight: their states, what the agent saw and what it planned."""

    scenario: Scenario
    frames: list[FrameSpec]
    states: list[core.SimState]
    observations: list[Observation]
    plans: list[Trajectory | AgentError] = dataclasses.field(default_factory=list)
    result: SceneResult | None = None


def pseudo_batch(agent: Agent, scenarios: list[Scenario], options: RolloutOptions, subscribers) -> list[SceneResult]:
    """Every frame of every scene planned (``batch_size`` observations per call) and scored in one call."""
    config = sensors_config(agent, options, "pseudo", options.traffic)
    started = time.perf_counter()
    for scenario in scenarios:
        for sub in subscribers:
            sub.on_scene_start(scenario, options, agent)
    scenes = [_prepare(agent, scenario, options, config) for scenario in scenarios]
    _plan(agent, [s for s in scenes if s.result is None], options)
    _score(scenes, options, started)
    for scene in scenes:
        if scene.result.scored:  # type: ignore[union-attr]
            _publish(scene, subscribers)
        for sub in subscribers:
            sub.on_scene_end(scene.result)
    return [scene.result for scene in scenes]  # type: ignore[misc]


def _prepare(agent: Agent, scenario: Scenario, options: RolloutOptions, config: EnvConfig) -> _Scene:
    try:
        frames = protocol_frames(scenario, options.protocol)
        sensors = core.Sensors(scenario, config)
        states = [core.reset(f.scenario, config, expert_log=scenario.ego.states) for f in frames]
        privileged = "privileged" in agent.sensors
        observations = [core.observe(s, sensors, privileged=privileged) for s in states]
    except Exception as err:
        scene = _Scene(scenario, [], [], [])
        scene.result = failed(scenario, scenario.id, options, "sim_error", describe(err))
        return scene
    return _Scene(scenario, frames, states, observations)


def _plan(agent: Agent, scenes: list[_Scene], options: RolloutOptions) -> None:
    """The agent's plans for every frame, ``batch_size`` observations per call across scenes."""
    pending = [(scene, obs) for scene in scenes for obs in scene.observations]
    while pending:
        chunk, pending = pending[: options.batch_size], pending[options.batch_size :]
        owners = [scene for scene, _ in chunk]
        plans = act(agent, [obs for _, obs in chunk], options.step_timeout, owners)
        for owner, plan in zip(owners, plans, strict=True):
            owner.plans.append(plan)
        # A scene that timed out has failed: its remaining frames are not planned.
        timeouts = {id(o): p for o, p in zip(owners, plans, strict=True) if isinstance(p, PlanTimeout)}
        for scene, _ in pending:
            if id(scene) in timeouts:
                scene.plans.append(timeouts[id(scene)])
        pending = [item for item in pending if id(item[0]) not in timeouts]


def _score(scenes: list[_Scene], options: RolloutOptions, started: float) -> None:
    """Check every scene's plans, then score the scenes that have them together (each alone on failure)."""
    ready, plans = [], []
    for scene in (s for s in scenes if s.result is None):
        try:
            plans.append({f.key: valid_poses(p, f.key) for f, p in zip(scene.frames, scene.plans, strict=True)})
            ready.append(scene)
        except PlanTimeout as err:
            scene.result = failed(scene.scenario, scene.scenario.id, options, "timeout", str(err))
        except AgentError as err:
            scene.result = failed(scene.scenario, scene.scenario.id, options, "agent_error", str(err))
    try:
        scored = score_pseudo_batch([s.scenario for s in ready], plans, options.protocol, options.scoring)
    except Exception:  # find which scene: score each alone, so only that one is a sim_error
        scored = [_score_alone(scene, p, options) for scene, p in zip(ready, plans, strict=True)]
    wall = time.perf_counter() - started
    for scene, score in zip(ready, scored, strict=True):
        if score is None:
            scene.result = dataclasses.replace(scene.result, wall_s=wall)  # type: ignore[arg-type]
        else:
            scene.result = pseudo_result(scene.scenario, options, score, wall)


def _score_alone(scene: _Scene, plans: dict, options: RolloutOptions) -> OneStageScore | TwoStageScore | None:
    try:
        return score_pseudo_batch([scene.scenario], [plans], options.protocol, options.scoring)[0]
    except Exception as err:
        scene.result = failed(scene.scenario, scene.scenario.id, options, "sim_error", describe(err))
        return None


def _publish(scene: _Scene, subscribers) -> None:
    scored = scene.result.detail  # type: ignore[union-attr]
    for frame, state, obs, plan in zip(scene.frames, scene.states, scene.observations, scene.plans, strict=True):
        stage = 2 if frame.key.startswith("s2") else 1
        event = StepEvent(scene.scenario.id, stage, frame.key, obs, plan, state, frame=scored.frames[frame.key])
        for sub in subscribers:
            sub.on_step(event)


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
