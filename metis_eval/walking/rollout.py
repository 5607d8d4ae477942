"""Walks through the run machinery: scenes in, typed ``SceneResult`` rows and walk recordings out.

The same chunks, pool, Ray actors, results store and deadline as driving runs use: a run's
worker calls :func:`walk_scenes` instead of :func:`metis_eval.rollout.run_scenes` when its suite
is a walking suite. Every agent call (``reset``, ``act``, ``act_batch``) runs under the run's step
deadline; what the agent raises or returns unusable is its scene's ``agent_error``, a call past
the deadline its ``timeout``, and anything else the harness's ``sim_error``. A scored walk's row
keeps what the tables need: an open-loop scene's samples (waypoints, flags, categories) for
CityWalker's table, a closed-loop walk's outcome for the walking rates.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from metis_eval.rollout.acting import AGENT_FAILURES, AgentError, PlanTimeout, StepTimeout, deadline, reset_agent
from metis_eval.rollout.results import SceneResult, check_step_timeout, describe
from metis_eval.walking import evaluate as ev
from scenarios.scenario import Scenario
from scenarios.walking import samples as smp

OPEN_KEYS = ("steps", "predicted", "truth", "predicted_arrived", "true_arrived", "categories")
CLOSED_EVENTS = (
    "person_collision_step",
    "vehicle_collision_step",
    "obstacle_collision_step",
    "off_walkable_step",
    "red_crossing_step",
)


@dataclasses.dataclass(frozen=True)
class WalkOptions:
    """How walks run.

    Attributes:
        mode: ``open-loop`` (CityWalker's protocol) or ``closed-loop``.
        step_timeout: Seconds one agent call may take (None: no limit).
    """

    mode: str = "open-loop"
    step_timeout: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("open-loop", "closed-loop"):
            raise ValueError(f"WalkOptions.mode: expected open-loop or closed-loop, found {self.mode!r}")
        if self.step_timeout is not None:
            check_step_timeout(self.step_timeout, "WalkOptions.step_timeout")


class _Timed:
    """The agent's calls under the deadline, failures typed (agent's or timeout)."""

    def __init__(self, agent, timeout: float | None) -> None:
        self.agent, self.timeout = agent, timeout

    def _call(self, fn, arg):
        try:
            with deadline(self.timeout):
                out = fn(arg)
        except StepTimeout as err:
            raise PlanTimeout(str(err)) from None
        except AGENT_FAILURES as err:  # the agent's own failure (sys.exit included): its scene's agent_error
            raise AgentError(f"{type(err).__name__}: {err}") from None
        return out

    def _checked(self, plan):
        try:
            plan.validate(self.agent.name)
        except Exception as err:  # a plan the walker cannot follow is the agent's error
            raise AgentError(f"invalid plan: {type(err).__name__}: {err}") from None
        return plan

    def batch(self, observations):
        plans = self._call(self.agent.act_batch, observations)
        if len(plans) != len(observations):
            raise AgentError(f"act_batch returned {len(plans)} plans for {len(observations)} observations")
        return [self._checked(p) for p in plans]

    def one(self, observation):
        return self._checked(self._call(self.agent.act, observation))


def walk_scenes(agent, scenarios: Sequence[Scenario], options: WalkOptions, subscribers=()) -> list[SceneResult]:
    """Walk every scene; subscribers see each scene start and end, a failed scene named and typed."""
    results = []
    for scenario in scenarios:
        for sub in subscribers:
            sub.on_scene_start(scenario, options, agent)
        result = _walk_one(agent, scenario, options)
        for sub in subscribers:
            sub.on_scene_end(result)
        results.append(result)
    return results


def _walk_one(agent, scenario: Scenario, options: WalkOptions) -> SceneResult:
    start = time.perf_counter()
    problem = reset_agent(agent, {"scene_id": scenario.id, "mode": options.mode}, options.step_timeout)
    if problem is not None:
        return failed_walk(scenario, options, _outcome(problem), str(problem), time.perf_counter() - start)
    timed = _Timed(agent, options.step_timeout)
    try:
        if options.mode == "open-loop":
            walk = ev.open_loop_scene(agent, scenario, plan_batch=timed.batch, reset=False)
        else:
            walk = ev.closed_loop_scene(agent, scenario, plan_one=timed.one, reset=False)
    except AgentError as err:
        return failed_walk(scenario, options, _outcome(err), str(err), time.perf_counter() - start)
    except Exception as err:  # the harness's own failure, never the agent's
        return failed_walk(scenario, options, "sim_error", describe(err), time.perf_counter() - start)
    return scored_walk(scenario, options, walk, time.perf_counter() - start)


def _outcome(err: AgentError) -> str:
    return "timeout" if isinstance(err, PlanTimeout) else "agent_error"


def failed_walk(scenario: Scenario | None, options, outcome: str, error: str, wall_s: float = 0.0, scene_id: str = ""):
    """A walk that did not score: zeros, the error kept, and in open loop its samples as standing still."""
    details = {}
    if scenario is not None and options.mode == "open-loop":
        details = open_details(standing_still(scenario))
    return SceneResult(
        scene_id=scene_id or scenario.id,
        scenario_type=scenario.scenario_type.value if scenario is not None else "unknown",
        mode=options.mode,
        traffic="log",
        outcome=outcome,
        error=error,
        epdms=0.0,
        pdms=0.0,
        subscores={},
        stages=(),
        wall_s=wall_s,
        protocol="one-stage",
        task="walk",
        details=details,
    )


def standing_still(scenario: Scenario) -> ev.OpenLoopScene:
    """A scene's samples answered with zero waypoints and never "arrived" (a failed agent's answer)."""
    samples = smp.walk_samples(scenario)
    return ev.OpenLoopScene(
        scenario.id,
        np.array([s.step for s in samples]),
        np.zeros((len(samples), smp.NUM_WAYPOINTS, 2)),
        np.array([s.waypoints for s in samples]),
        np.zeros(len(samples), dtype=bool),
        np.array([s.arrived for s in samples], dtype=bool),
        np.array([s.categories for s in samples], dtype=bool),
    )


def scored_walk(scenario: Scenario, options, walk, wall_s: float) -> SceneResult:
    """A scored walk with its row's details and headline numbers."""
    details = open_details(walk) if isinstance(walk, ev.OpenLoopScene) else closed_details(walk)
    return SceneResult(
        scene_id=scenario.id,
        scenario_type=scenario.scenario_type.value,
        mode=options.mode,
        traffic="log",
        outcome="scored",
        error="",
        epdms=0.0,
        pdms=0.0,
        subscores=headline(details, options.mode),
        stages=(),
        wall_s=wall_s,
        detail=walk,
        protocol="one-stage",
        task="walk",
        details=details,
    )


def _number(value: float | None) -> float | None:
    """A float for JSON, None for NaN (strict JSON has no NaN)."""
    return None if value is None or math.isnan(value) else float(value)


def open_details(scene: ev.OpenLoopScene) -> dict[str, Any]:
    """An open-loop scene's samples as JSON data (what CityWalker's table is pooled from)."""
    return {
        "steps": scene.steps.astype(int).tolist(),
        "predicted": scene.predicted.astype(np.float64).tolist(),  # unrounded: the row's table is the walk's
        "truth": scene.truth.astype(np.float64).tolist(),
        "predicted_arrived": scene.predicted_arrived.astype(bool).tolist(),
        "true_arrived": scene.true_arrived.astype(bool).tolist(),
        "categories": scene.categories.astype(bool).tolist(),
    }


def open_scene(scene_id: str, details: dict[str, Any]) -> ev.OpenLoopScene:
    """The ``OpenLoopScene`` a row's details hold."""
    return ev.OpenLoopScene(
        scene_id=scene_id,
        steps=np.asarray(details["steps"], dtype=np.int64),
        predicted=np.asarray(details["predicted"], dtype=np.float64).reshape(-1, 5, 2),
        truth=np.asarray(details["truth"], dtype=np.float64).reshape(-1, 5, 2),
        predicted_arrived=np.asarray(details["predicted_arrived"], dtype=bool),
        true_arrived=np.asarray(details["true_arrived"], dtype=bool),
        categories=np.asarray(details["categories"], dtype=bool).reshape(-1, 6),
    )


def closed_details(walk: ev.ClosedLoopWalk) -> dict[str, Any]:
    """A closed-loop walk's outcome as JSON data."""
    outcome = walk.outcome
    return {
        "arrived": outcome.arrived,
        "safe": outcome.safe,
        "success": outcome.success,
        "arrival_step": outcome.arrival_step,
        **{name: getattr(outcome, name) for name in CLOSED_EVENTS},
        "final_distance_m": round(float(outcome.final_distance_m), 3),
    }


def headline(details: dict[str, Any], mode: str) -> dict[str, float]:
    """A walk's per-scene numbers for the row's sub-scores (NaN-free)."""
    if mode == "closed-loop":
        return {k: float(details[k]) for k in ("success", "arrived", "safe")} | {
            "final_distance_m": float(details["final_distance_m"])
        }
    samples = ev.pooled([open_scene("", details)])
    maoe = samples.maoe[np.isfinite(samples.maoe)]
    return {"l2": float(np.mean(samples.l2)), "maoe": float(np.mean(maoe)) if maoe.size else 0.0}


class WalkRecorder:
    """A subscriber writing one walk recording per scored scene (``<scene>.<mode>.mcap``)."""

    def __init__(self, out_dir: str | Path, header: dict[str, Any]) -> None:
        self.out_dir, self.header = Path(out_dir), dict(header)
        self._scenes: dict[str, Scenario] = {}

    def on_scene_start(self, scenario: Scenario, options, agent) -> None:
        """Remember the scene (its recording embeds it)."""
        self._scenes[scenario.id] = scenario

    def on_step(self, event) -> None:
        """Walks publish no steps."""

    def on_scene_end(self, result: SceneResult) -> None:
        """Write the walk's file if it scored."""
        from metis_eval.walking.record import record_walk

        scenario = self._scenes.pop(result.scene_id, None)
        if result.outcome == "scored" and scenario is not None:
            record_walk(self.out_dir, scenario, self.header, result.detail)


def recorded_details(recording) -> dict[str, Any]:
    """The row details a walk recording (:class:`metis_eval.walking.record.WalkRecording`) implies.

    ``metis-eval verify --rescore`` compares them with the stored row: the same numbers, or the
    row and its file disagree.
    """
    if recording.mode == "closed-loop":
        result = recording.result
        keys = ("arrived", "safe", "success", "arrival_step", *CLOSED_EVENTS)
        return {k: result[k] for k in keys} | {"final_distance_m": round(float(result["final_distance_m"]), 3)}
    samples = smp.walk_samples(recording.scenario)
    plans = recording.plans
    return open_details(
        ev.OpenLoopScene(
            recording.scenario.id,
            np.array([p.step for p in plans], dtype=np.int64),
            np.array([p.waypoints for p in plans], dtype=np.float64).reshape(-1, smp.NUM_WAYPOINTS, 2),
            np.array([s.waypoints for s in samples], dtype=np.float64).reshape(-1, smp.NUM_WAYPOINTS, 2),
            np.array([p.arrived for p in plans], dtype=bool),
            np.array([s.arrived for s in samples], dtype=bool),
            np.array([s.categories for s in samples], dtype=bool).reshape(-1, 6),
        )
    )
