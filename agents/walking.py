"""Walkers: the typed boundary of the urban-navigation task, and its baselines.

A walking agent sees a :class:`WalkObservation` (the front camera at eye height, the target in
its own frame, its recent path) and answers a :class:`WalkPlan`: CityWalker's 5 waypoints, 1 s
apart, in its frame, and whether it thinks it has arrived. Walking agents share the driving
agents' registry; their ``task`` is ``"walk"``, and a suite of the other task refuses them.

Baselines:

- ``straight_to_target``: walk straight at the target at 1.3 m/s (stop on it).
- ``walking_expert``: the logged expert's future (privileged: it reads the log; an oracle).
- ``walking_planner``: the privileged planner, the walking analogue of PDM-Closed: a shortest
  path to the target on the walkable area around the obstacles and the people standing still,
  walked at 1.3 m/s, with a wait at a kerb whose crosswalk shows red.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import shapely

from agents.types import Privileged
from scenarios.types import AgentType
from scenarios.walking import samples as smp

WALK_SPEED_MPS = 1.3


@dataclasses.dataclass(frozen=True)
class WalkObservation:
    """What a walker sees at one planning step.

    Attributes:
        camera: (H, W, 3) uint8 front camera at eye height, or None if not requested.
        target: (2,) float64 metres, the target in the walker's frame (x forward, y left).
        history: (N, 2) float64 metres, recent positions in the walker's frame, oldest first,
            the last one (0, 0).
        speed: The walker's current speed, m/s.
        time_s: Scene time in s (0 at the scene's current time).
        scene_id: The scene being walked.
        privileged: Ground truth, only for agents that declare the ``privileged`` sensor.
    """

    camera: np.ndarray | None
    target: np.ndarray
    history: np.ndarray
    speed: float
    time_s: float
    scene_id: str
    privileged: Privileged | None = None


@dataclasses.dataclass(frozen=True)
class WalkPlan:
    """CityWalker's answer.

    Attributes:
        waypoints: (5, 2) float64 metres, positions 1..5 s ahead in the walker's frame.
        arrived: Whether the walker believes it is at the target.
    """

    waypoints: np.ndarray
    arrived: bool

    def validate(self, agent: str) -> None:
        """Raise ValueError naming the agent when the plan is malformed."""
        waypoints = np.asarray(self.waypoints)
        if waypoints.shape != (smp.NUM_WAYPOINTS, 2) or not np.isfinite(waypoints).all():
            raise ValueError(
                f"agent {agent}: WalkPlan.waypoints must be finite, shape ({smp.NUM_WAYPOINTS}, 2); "
                f"got {waypoints.shape}"
            )


class BaseWalkAgent(abc.ABC):
    """Defaults every walker shares: stateless reset, batches as a loop; subclasses define ``act``."""

    name = "base_walker"
    task = "walk"
    sensors: frozenset[str] = frozenset()

    def reset(self, info: Mapping[str, Any]) -> None:
        """Start a new scene (nothing to forget by default)."""
        return None  # a default, not an abstract hook: stateless walkers keep it

    @abc.abstractmethod
    def act(self, observation: WalkObservation) -> WalkPlan:
        """One plan for one observation."""

    def act_batch(self, observations: Sequence[WalkObservation]) -> list[WalkPlan]:
        """One plan per observation."""
        return [self.act(o) for o in observations]


def straight_waypoints(target: np.ndarray, speed: float = WALK_SPEED_MPS) -> np.ndarray:
    """(5, 2): positions 1..5 s along the straight line to ``target`` at ``speed``, none past it."""
    distance = float(np.linalg.norm(target))
    direction = target / distance if distance > 1e-9 else np.array([1.0, 0.0])
    reach = np.minimum(speed * np.arange(1, smp.NUM_WAYPOINTS + 1), distance)
    return reach[:, None] * direction[None]


class StraightToTargetAgent(BaseWalkAgent):
    """Straight at the target at a fixed walking speed; "arrived" within the arrival radius.

    Args:
        speed: Walking speed in m/s.
    """

    name = "straight_to_target"

    def __init__(self, speed: float = WALK_SPEED_MPS) -> None:
        self.speed = speed

    def act(self, observation: WalkObservation) -> WalkPlan:
        """The straight line; arrived when the target is within the arrival radius."""
        arrived = float(np.linalg.norm(observation.target)) <= smp.ARRIVAL_RADIUS_M
        return WalkPlan(straight_waypoints(observation.target, self.speed), arrived)


class WalkingExpertAgent(BaseWalkAgent):
    """The logged expert's next 5 s (privileged): CityWalker's ground truth, an oracle row."""

    name = "walking_expert"
    sensors = frozenset({"privileged"})

    def act(self, observation: WalkObservation) -> WalkPlan:
        """The log's positions 1..5 s ahead; held at the last logged one past the log's end."""
        world = observation.privileged
        if world is None:
            raise ValueError("walking_expert needs the privileged sensor")
        scenario, step = world.scenario, world.step
        steps = np.minimum(step + smp.WAYPOINT_STEPS * np.arange(1, smp.NUM_WAYPOINTS + 1), scenario.num_steps - 1)
        waypoints = smp.to_local_points(scenario.ego.states[steps, :2], world.ego_state[:3])
        return WalkPlan(waypoints, float(np.linalg.norm(observation.target)) <= smp.ARRIVAL_RADIUS_M)


class WalkingPlannerAgent(BaseWalkAgent):
    """The privileged planner: the walking analogue of PDM-Closed (it reads the world state).

    It plans the shortest path to the target on the walkable area, around static obstacles,
    people standing still and where the people walking nearby are now and will be in 1 s at
    their current velocity; it walks the path at ``speed``, stands while someone is within
    ``YIELD_M`` ahead, and waits at the kerb while the crosswalk just ahead shows red.

    Args:
        speed: Walking speed in m/s.
    """

    name = "walking_planner"
    sensors = frozenset({"privileged"})

    def __init__(self, speed: float = WALK_SPEED_MPS) -> None:
        self.speed = speed
        self._grounds: dict[str, Any] = {}

    def act(self, observation: WalkObservation) -> WalkPlan:
        """Waypoints along the planned path; the straight line if no path is found."""
        from scenarios.walking import scenes as ws  # the planner's geometry: shapely and scipy

        world = observation.privileged
        if world is None:
            raise ValueError("walking_planner needs the privileged sensor")
        scenario = world.scenario
        if scenario.id not in self._grounds:
            self._grounds = {scenario.id: ws.ground(scenario)}  # one scene at a time: keep one
        where = self._grounds[scenario.id]
        here = world.ego_state[:2]
        people = _people_nearby(world)
        blockers = ws.blockers_at(scenario, world.step) + [shapely.Point(p).buffer(0.3) for p in people]
        path = ws.plan_path(where, here, scenario.walk.target, blockers)
        arrived = float(np.linalg.norm(observation.target)) <= smp.ARRIVAL_RADIUS_M
        if path is None:
            return WalkPlan(straight_waypoints(observation.target, self.speed), arrived)
        path = np.vstack([here[None], path])
        if ws.red_kerb_ahead(where, path, world.step) or _someone_ahead(world, path, people):
            return WalkPlan(np.zeros((smp.NUM_WAYPOINTS, 2)), arrived)
        return WalkPlan(smp.to_local_points(_along(path, self.speed), world.ego_state[:3]), arrived)


YIELD_M = 1.2
NEARBY_M = 5.0


def _people_nearby(world: Privileged) -> np.ndarray:
    """(N, 2) where the people within ``NEARBY_M`` are now and will be in 1 s (constant velocity)."""
    frames, here = world.frames, world.ego_state[:2]
    live = (frames.agent_type == AgentType.PEDESTRIAN) & frames.valid[:, 0]
    now = np.stack([frames.x[live, 0], frames.y[live, 0]], axis=-1)
    soon = now + np.stack([frames.vx[live, 0], frames.vy[live, 0]], axis=-1)
    near = np.linalg.norm(now - here, axis=-1) < NEARBY_M
    return np.vstack([now[near], soon[near]])


def _someone_ahead(world: Privileged, path: np.ndarray, people: np.ndarray) -> bool:
    """Someone within ``YIELD_M`` of the walker and in front of it along the path."""
    if people.shape[0] == 0:
        return False
    here = world.ego_state[:2]
    direction = path[min(3, len(path) - 1)] - here
    direction = direction / max(float(np.linalg.norm(direction)), 1e-9)
    offset = people - here
    distance = np.linalg.norm(offset, axis=-1)
    return bool(((distance < YIELD_M) & (offset @ direction > 0.5 * distance)).any())


def _along(path: np.ndarray, speed: float) -> np.ndarray:
    """(5, 2) world points 1..5 s along ``path`` at ``speed`` (held at its end)."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=-1))])
    s = np.minimum(speed * np.arange(1, smp.NUM_WAYPOINTS + 1), arc[-1])
    return np.stack([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])], axis=-1)
