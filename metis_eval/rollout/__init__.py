"""Rollouts: run an agent on scenes in a mode and return typed per-stage and per-scene results.

- ``pseudo`` (NAVSIM v2): the agent plans once at each two-stage frame (t0 and t0 - 0.5 s,
  then every stage-2 variant and its previous frame); plans are tracked for 4 s and scored with
  NAVSIM's two-stage aggregation.
- ``closed-loop``: the agent replans every 0.5 s; stage 1 drives 4 s from the logged start,
  stage 2 continues 4 s from where the ego really is, with reactive traffic; each stage is
  scored on what was driven and the scene score is stage 1 x stage 2.

Scenes run in lockstep batches so the agent sees one ``act_batch`` call per step (pseudo mode:
per ``batch_size`` frames), and a batch is scored in one call. The loop only publishes events;
recording, logging and progress are subscribers.

Modules: :mod:`~metis_eval.rollout.results` (options, results, events),
:mod:`~metis_eval.rollout.acting` (calling the agent), :mod:`~metis_eval.rollout.pseudo` and
:mod:`~metis_eval.rollout.closed_loop` (the two modes).
"""

from __future__ import annotations

from collections.abc import Sequence

from agents.base import Agent
from metis_eval.rollout.acting import AgentError, PlanTimeout, StepTimeout, reset_agent
from metis_eval.rollout.closed_loop import closed_loop_batch, score_terminated
from metis_eval.rollout.pseudo import pseudo_batch, pseudo_result
from metis_eval.rollout.results import (
    HEADLINE,
    OUTCOMES,
    RolloutOptions,
    RolloutSubscriber,
    SceneResult,
    StageResult,
    StepEvent,
    failed,
)
from scenarios.scenario import Scenario

__all__ = [
    "HEADLINE",
    "OUTCOMES",
    "AgentError",
    "PlanTimeout",
    "RolloutOptions",
    "RolloutSubscriber",
    "SceneResult",
    "StageResult",
    "StepEvent",
    "StepTimeout",
    "failed",
    "pseudo_result",
    "rollout",
    "run_scenes",
    "score_terminated",
]


def run_scenes(
    agent: Agent,
    scenarios: Sequence[Scenario],
    options: RolloutOptions = RolloutOptions(),
    subscribers: Sequence[RolloutSubscriber] = (),
) -> list[SceneResult]:
    """Run ``agent`` on every scene, ``options.batch_size`` scenes in lockstep.

    Subscribers see every scene start and end, in the order the scenes finish; a scene whose
    ``reset`` raises or overstays the step timeout ends at once (``agent_error`` / ``timeout``).
    """
    results: dict[int, SceneResult] = {}
    runner = closed_loop_batch if options.mode == "closed-loop" else pseudo_batch
    for i in range(0, len(scenarios), options.batch_size):
        group = list(enumerate(scenarios[i : i + options.batch_size], start=i))
        ready = []
        for k, scenario in group:
            problem = reset_agent(agent, _reset_info(scenario, options), options.step_timeout)
            if problem is None:
                ready.append((k, scenario))
                continue
            outcome = "timeout" if isinstance(problem, PlanTimeout) else "agent_error"
            results[k] = _failed_at_reset(agent, scenario, options, outcome, str(problem), subscribers)
        driven = runner(agent, [s for _, s in ready], options, list(subscribers)) if ready else []
        results.update(zip([k for k, _ in ready], driven, strict=True))
    return [results[k] for k in range(len(scenarios))]


def _reset_info(scenario: Scenario, options: RolloutOptions) -> dict:
    return {"scene_id": scenario.id, "mode": options.mode, "traffic": options.traffic, "protocol": options.protocol}


def _failed_at_reset(agent, scenario, options, outcome: str, error: str, subscribers) -> SceneResult:
    result = failed(scenario, scenario.id, options, outcome, error)
    for sub in subscribers:
        sub.on_scene_start(scenario, options, agent)
    for sub in subscribers:
        sub.on_scene_end(result)
    return result


def rollout(
    agent: Agent,
    scenario: Scenario,
    options: RolloutOptions = RolloutOptions(),
    subscribers: Sequence[RolloutSubscriber] = (),
) -> SceneResult:
    """Run ``agent`` on one scene."""
    return run_scenes(agent, [scenario], options, subscribers)[0]
