"""CityWalker-style samples of a walking scene: 5 future waypoints, a target, categories.

A sample is taken every ``SAMPLE_EVERY_STEPS`` from the scene's current step while 5 s of
future remain. Its ground truth is the expert's position at 1, 2, 3, 4 and 5 s ahead in the
walker's frame at the sample step (x forward, y left), and whether the walker is already
within ``ARRIVAL_RADIUS_M`` of the target ("arrived").

Categories, multi-label, computed from the sample's content with these thresholds:

- ``crowd``: at least ``CROWD_COUNT`` other people within ``CROWD_RADIUS_M`` of the walker.
- ``proximity``: another person within ``PROXIMITY_M`` of the walker.
- ``turn``: the ground-truth path turns by more than ``TURN_DEG`` (between the direction to the
  first waypoint and the last waypoint's segment, both at least 0.5 m long).
- ``crossing``: the walker or a ground-truth waypoint on a crosswalk.
- ``detour``: the straight line toward the target (its first ``DETOUR_LOOKAHEAD_M``) passes
  within ``DETOUR_CLEARANCE_M`` of an obstacle or a standing person, and some ground-truth
  waypoint points more than ``DETOUR_DEG`` away from the target: the right action is not
  "head straight for it".
- ``other``: none of the above.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from scenarios.geometry import box_corners, to_local
from scenarios.scenario import Scenario
from scenarios.types import AgentType

NUM_WAYPOINTS = 5
WAYPOINT_STEPS = 10
"""Steps between waypoints: 1 s at the log's 10 Hz."""
SAMPLE_EVERY_STEPS = 10
ARRIVAL_RADIUS_M = 2.0
CROWD_COUNT = 5
CROWD_RADIUS_M = 6.0
PROXIMITY_M = 2.0
TURN_DEG = 30.0
DETOUR_DEG = 15.0
DETOUR_LOOKAHEAD_M = 6.5
DETOUR_CLEARANCE_M = 0.6
STANDING_SPEED_MPS = 0.05

CATEGORIES: tuple[str, ...] = ("turn", "crossing", "detour", "proximity", "crowd", "other")


@dataclasses.dataclass(frozen=True)
class WalkSample:
    """One open-loop sample.

    Attributes:
        scene_id: The scene it is cut from.
        step: The sample's step in the scene's log.
        waypoints: (5, 2) metres, ground-truth positions 1..5 s ahead, walker frame.
        target: (2,) metres, the target in the walker frame.
        arrived: whether the walker is within ``ARRIVAL_RADIUS_M`` of the target.
        categories: (6,) bool, membership of each of ``CATEGORIES``.
    """

    scene_id: str
    step: int
    waypoints: np.ndarray
    target: np.ndarray
    arrived: bool
    categories: np.ndarray


def to_local_points(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(N, 2) world points in the frame of ``pose`` (x, y, heading)."""
    poses = np.concatenate([points, np.zeros((len(points), 1))], axis=-1)
    return to_local(poses, pose)[:, :2]


def sample_steps(scenario: Scenario) -> list[int]:
    """The steps samples are taken at."""
    last = scenario.num_steps - 1 - NUM_WAYPOINTS * WAYPOINT_STEPS
    return list(range(scenario.current_index, last + 1, SAMPLE_EVERY_STEPS))


def walk_samples(scenario: Scenario) -> list[WalkSample]:
    """Every sample of a walking scene.

    Raises:
        ValueError: a scene without a walking task.
    """
    if scenario.walk is None:
        raise ValueError(f"{scenario.id}: not a walking scene (no walk task)")
    return [_sample(scenario, step) for step in sample_steps(scenario)]


def _sample(scenario: Scenario, step: int) -> WalkSample:
    pose = scenario.ego.states[step, :3]
    future = scenario.ego.states[step + WAYPOINT_STEPS * np.arange(1, NUM_WAYPOINTS + 1), :2]
    waypoints = to_local_points(future, pose)
    target = to_local_points(scenario.walk.target[None], pose)[0]
    arrived = bool(np.linalg.norm(scenario.walk.target - pose[:2]) <= ARRIVAL_RADIUS_M)
    return WalkSample(scenario.id, step, waypoints, target, arrived, categories(scenario, step, waypoints, target))


def _people(scenario: Scenario, step: int) -> np.ndarray:
    tracks = scenario.tracks
    rows = (tracks.agent_type == AgentType.PEDESTRIAN) & tracks.valid[:, step]
    return np.stack([tracks.x[rows, step], tracks.y[rows, step]], axis=-1)


def blockers(scenario: Scenario, step: int) -> shapely.Geometry:
    """Static obstacles and people standing still at ``step``, as one geometry."""
    tracks = scenario.tracks
    live = tracks.valid[:, step]
    static = live & (tracks.agent_type == AgentType.STATIC)
    speed = np.hypot(tracks.vx[:, step], tracks.vy[:, step])
    standing = live & (tracks.agent_type == AgentType.PEDESTRIAN) & (speed < STANDING_SPEED_MPS)
    rows = np.flatnonzero(static | standing)
    corners = box_corners(
        tracks.x[rows, step], tracks.y[rows, step], tracks.heading[rows, step], tracks.length[rows], tracks.width[rows]
    )
    return shapely.union_all(shapely.polygons(corners)) if rows.size else shapely.GeometryCollection()


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    cosine = float(a @ b) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-9)
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


def categories(scenario: Scenario, step: int, waypoints: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(6,) bool: the sample's categories, in ``CATEGORIES`` order (see the module docstring)."""
    position = scenario.ego.states[step, :2]
    people = _people(scenario, step)
    distance = np.linalg.norm(people - position, axis=-1) if people.size else np.zeros(0)
    crowd = int((distance <= CROWD_RADIUS_M).sum()) >= CROWD_COUNT
    proximity = bool((distance <= PROXIMITY_M).any())
    first, last = waypoints[0], waypoints[-1] - waypoints[-2]
    turn = min(np.linalg.norm(first), np.linalg.norm(last)) >= 0.5 and _angle(first, last) > TURN_DEG
    world = scenario.ego.states[step + WAYPOINT_STEPS * np.arange(1, NUM_WAYPOINTS + 1), :2]
    points = np.vstack([position[None], world])
    crossing = any(
        shapely.contains_xy(shapely.Polygon(c.polygon), points[:, 0], points[:, 1]).any()
        for c in scenario.roadmap.crosswalks
    )
    detour = _detour(scenario, step, waypoints, target)
    labels = [turn, crossing, detour, proximity, crowd]
    return np.array([*labels, not any(labels)], dtype=bool)


def _detour(scenario: Scenario, step: int, waypoints: np.ndarray, target: np.ndarray) -> bool:
    distance = float(np.linalg.norm(target))
    if distance < 1.0 or max(_angle(w, target) for w in waypoints) <= DETOUR_DEG:
        return False
    position, heading = scenario.ego.states[step, :2], scenario.ego.states[step, 2]
    rotation = np.array([[np.cos(heading), -np.sin(heading)], [np.sin(heading), np.cos(heading)]])
    ahead = position + rotation @ (target * min(1.0, DETOUR_LOOKAHEAD_M / distance))
    blocking = blockers(scenario, step)
    if blocking.is_empty:
        return False
    return bool(shapely.LineString([position, ahead]).distance(blocking) < DETOUR_CLEARANCE_M)
