"""Calling the agent: batched planning with per-observation fallbacks, timeouts, plan checks."""

from __future__ import annotations

import contextlib
import signal
import threading

import numpy as np

from agents.base import Agent
from agents.types import Observation, Trajectory
from metis_eval.env.config import EnvConfig
from metis_eval.rollout.results import RolloutOptions
from metrics.scoring import PlanError, validate_plan


class AgentError(Exception):
    """The agent raised or returned an unusable plan."""


class StepTimeout(BaseException):
    """A planning call ran past ``RolloutOptions.step_timeout``."""


AGENT_FAILURES = (Exception, SystemExit)
"""What an agent call may raise that is its own scene's ``agent_error``: ``sys.exit()`` in ``act``
included, which would otherwise end the worker and read as the harness's failure."""


# Where a run's worker reports each agent call's start and end to its supervisor, which keeps the
# call's deadline in its own memory by its own clock: nothing in this process can move it (it
# ends a worker that overstays, which an agent can neither catch nor block: a busy C loop, a
# swallowed StepTimeout). None: no supervisor (a run in this process).
_report = None


def supervise(report) -> None:
    """Report every agent call to a supervisor: ``report(("call", seconds))``, then ``report(("idle", None))``."""
    global _report
    _report = report


@contextlib.contextmanager
def deadline(seconds: float | None, what: str = "plan"):
    """Bound an agent call (``act``, ``act_batch``, ``reset``, building the agent) to ``seconds``.

    In the main thread a SIGALRM raises :class:`StepTimeout` at the deadline, so a cooperative
    agent times out without losing its process. Under a supervisor (a run's worker processes)
    the call's start and end are also reported, for it to enforce the deadline from outside.
    """
    report = _report if seconds else None
    if report is not None:
        report(("call", float(seconds)))
    try:
        with _alarm(seconds, what):
            yield
    finally:
        if report is not None:
            report(("idle", None))


@contextlib.contextmanager
def _alarm(seconds: float | None, what: str):
    if not seconds or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum, frame):
        raise StepTimeout(f"the agent took longer than {seconds:g} s to {what} (step timeout)")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def sensors_config(agent: Agent, options: RolloutOptions, mode: str, traffic: str) -> EnvConfig:
    """The environment configuration a mode runs with: the sensors this agent asks for."""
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


def reset_agent(agent: Agent, info: dict, timeout: float | None) -> AgentError | None:
    """``agent.reset(info)`` under the step timeout; the typed failure if it raised or overstayed."""
    try:
        with deadline(timeout, "reset"):
            agent.reset(info)
    except StepTimeout as err:
        return PlanTimeout(str(err))
    except AGENT_FAILURES as err:  # the agent's own failure: its scene's agent_error
        return AgentError(f"reset: {type(err).__name__}: {err}")
    return None


def act(
    agent: Agent, observations: list[Observation], timeout: float | None = None, scenes: list | None = None
) -> list[Trajectory | AgentError]:
    """Plans for a batch; if the batch call fails or times out, each observation is retried alone.

    A batch that times out is retried one observation at a time, each with the full timeout, so
    only the scenes whose own planning hangs end as ``timeout``.

    Args:
        scenes: Which scene each observation belongs to (default: each its own). Once one of a
            scene's observations times out alone, the scene's others in the batch are not
            planned: the scene has already failed, and a hanging agent costs one timeout per
            scene instead of one per frame.
    """
    try:
        with deadline(timeout):
            return _act_unguarded(agent, observations)
    except StepTimeout as err:
        if len(observations) == 1:
            return [PlanTimeout(str(err))]
    out: list[Trajectory | AgentError] = []
    timed_out: dict[int, PlanTimeout] = {}
    for k, observation in enumerate(observations):
        scene = id(scenes[k]) if scenes is not None else k
        if scene in timed_out:
            out.append(timed_out[scene])
            continue
        try:
            with deadline(timeout):
                out += _act_unguarded(agent, [observation])
        except StepTimeout as err:
            timed_out[scene] = PlanTimeout(str(err))
            out.append(timed_out[scene])
    return out


def _act_unguarded(agent: Agent, observations: list[Observation]) -> list[Trajectory | AgentError]:
    try:
        plans = agent.act_batch(observations)
        if len(plans) != len(observations):
            raise AgentError(f"act_batch returned {len(plans)} plans for {len(observations)} observations")
        return list(plans)
    except AGENT_FAILURES:
        out: list[Trajectory | AgentError] = []
        for observation in observations:
            try:
                out.append(agent.act(observation))
            except AGENT_FAILURES as err:
                out.append(AgentError(f"{type(err).__name__}: {err}"))
        return out


def plan_poses(plan: Trajectory | AgentError | object) -> np.ndarray:
    """The poses of what the agent returned (an :class:`AgentError` it produced is raised)."""
    if isinstance(plan, AgentError):
        raise plan
    poses = getattr(plan, "poses", None)
    if poses is None:
        raise AgentError(f"the agent returned a {type(plan).__name__}, expected a Trajectory")
    return np.asarray(poses)


def valid_poses(plan, key: str) -> np.ndarray:
    """The plan's (8, 3) poses, checked; an unusable plan raises :class:`AgentError` naming ``key``."""
    try:
        return validate_plan(plan_poses(plan), f"plan[{key}]")
    except PlanError as err:
        raise AgentError(f"invalid plan: {err}") from None
