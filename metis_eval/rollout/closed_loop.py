"""Closed loop: scenes replan every 0.5 s in lockstep; stage 2 continues from where the ego is."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from agents.base import Agent
from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from metis_eval.rollout.acting import AgentError, PlanTimeout, act, sensors_config, valid_poses
from metis_eval.rollout.results import RolloutOptions, SceneResult, StageResult, StepEvent, describe, failed
from metrics.aggregate import closed_loop_scene
from metrics.scoring import ScoringOptions, StageScore
from scenarios.scenario import Scenario
from scenarios.types import STAGE_STEPS


@dataclasses.dataclass
class _Live:
    scenario: Scenario
    state: core.SimState
    sensors: core.Sensors
    started: float
    stage_scores: list[StageScore] = dataclasses.field(default_factory=list)
    error: SceneResult | None = None


def closed_loop_batch(
    agent: Agent, scenarios: list[Scenario], options: RolloutOptions, subscribers
) -> list[SceneResult]:
    """The scenes driven in lockstep: one planning call per replanning round, both stages each."""
    config = sensors_config(agent, options, "closed-loop", options.traffic)
    live = []
    for scenario in scenarios:
        for sub in subscribers:
            sub.on_scene_start(scenario, options, agent)
        started = time.perf_counter()
        try:
            live.append(_Live(scenario, core.reset(scenario, config), core.Sensors(scenario, config), started))
        except Exception as err:
            entry = _Live(scenario, None, None, started)  # type: ignore[arg-type]
            entry.error = failed(scenario, scenario.id, options, "sim_error", describe(err))
            live.append(entry)
    privileged = "privileged" in agent.sensors
    results: dict[int, SceneResult] = {}
    for _ in range(2 * STAGE_STEPS // config.replan_steps + 2):
        _finish_ended(live, results, options, subscribers)  # as each scene ends, not at the batch's end
        active = [s for s in live if s.error is None and len(s.stage_scores) < 2]
        if not active:
            break
        observations = [core.observe(s.state, s.sensors, privileged=privileged) for s in active]
        plans = act(agent, observations, options.step_timeout)
        ready = [
            (s, obs, plan)
            for s, obs, plan in zip(active, observations, plans, strict=True)
            if _accept(s, plan, options)
        ]
        _step_all(ready, options, subscribers)
        _end_stages([s for s, _, _ in ready if s.error is None and s.state.done], options, config)
    for k, s in enumerate(live):
        if k not in results:
            results[k] = _finish(s, options, subscribers)
    return [results[k] for k in range(len(live))]


def _finish_ended(live: list[_Live], results: dict, options: RolloutOptions, subscribers) -> None:
    for k, s in enumerate(live):
        if k not in results and (s.error is not None or len(s.stage_scores) == 2):
            results[k] = _finish(s, options, subscribers)


def _fail(s: _Live, options: RolloutOptions, outcome: str, error: str) -> None:
    s.error = failed(s.scenario, s.scenario.id, options, outcome, error, time.perf_counter() - s.started)


def _accept(s: _Live, plan, options: RolloutOptions) -> bool:
    """Whether a scene's plan can be executed; if not, the scene ends with the agent's typed outcome."""
    try:
        valid_poses(plan, f"{s.scenario.id}@{s.state.step}")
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
        _fail(s, options, "sim_error", describe(err))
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
            _fail(s, options, "sim_error", describe(err))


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
