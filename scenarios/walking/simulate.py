"""A walking scene's people over time: a social-force crowd around an expert walker.

Crowd members follow their own grid paths with Helbing and Molnar's social force (a drive
toward a point ``LOOKAHEAD_M`` ahead on the path, exponential repulsion from every other person,
the expert included, turned slightly so that people meeting head-on pass on their right); they
never step out of the walkable area nor within ``CONTACT_M`` of anyone (such a step is not taken).
Standing groups do not move. The expert walks its planned path at its preferred speed and slows
or stops for what a careful walker stops for: a person close ahead, a crosswalk whose light is
red before it steps in, and any vehicle that is, or within ``VEHICLE_HORIZON_S`` will be, near
the next stretch of its path. The vehicles are the scene's log (they do not react to people),
so the expert does the yielding.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from scenarios.geometry import box_corners
from scenarios.types import SIM_DT

PERSON_RADIUS_M = 0.3
RELAXATION_S = 0.5
REPULSION_MPS2 = 2.0
REPULSION_RANGE_M = 0.5
PASS_RIGHT_DEG = 25.0
"""The repulsion is turned this far counter-clockwise from the line between two people, so people
meeting head-on both step to their right instead of stopping nose to nose."""
LOOKAHEAD_M = 1.0
MAX_SPEED_FACTOR = 1.3
YIELD_DISTANCE_M = 1.2
SLOW_DISTANCE_M = 2.2
CROSSWALK_STOP_M = 1.0
VEHICLE_MARGIN_M = 1.0
VEHICLE_HORIZON_S = 2.0
PATH_LOOKAHEAD_M = 3.0
EXPERT_ACCEL_MPS2 = 1.5
CONTACT_M = 0.7
"""Nobody takes a step that ends closer than this to another person's centre (0.6 m is touching)."""


@dataclasses.dataclass(frozen=True)
class PathWalker:
    """Someone who walks a path.

    Attributes:
        path: (K, 2) metres, resampled densely (every 0.25 m or so).
        speed: preferred speed, m/s.
        start_step: the step at which they appear at the path's start.
    """

    path: np.ndarray
    speed: float
    start_step: int = 0


@dataclasses.dataclass(frozen=True)
class VehicleBoxes:
    """The scene's vehicles over T steps.

    Attributes:
        boxes: (T, M, 5) boxes (x, y, heading, length, width), metres and radians.
        valid: (T, M) bool.
        velocity: (T, M, 2) world-frame velocities, m/s.
    """

    boxes: np.ndarray
    valid: np.ndarray
    velocity: np.ndarray


@dataclasses.dataclass(frozen=True)
class WalkScene:
    """Everything a walk is simulated against.

    Attributes:
        expert: the expert's path and speed.
        crowd: moving people.
        standing: (S, 2) metres, people who stand still all scene long.
        vehicles: the logged vehicles.
        free: where a person's centre may be (the walkable area minus obstacles).
        crosswalks: crosswalk polygons; crosswalk_red (T, K) pedestrian light red per step.
        num_steps: T.
    """

    expert: PathWalker
    crowd: tuple[PathWalker, ...]
    standing: np.ndarray
    vehicles: VehicleBoxes
    free: shapely.Geometry
    crosswalks: tuple[shapely.Geometry, ...]
    crosswalk_red: np.ndarray
    num_steps: int


@dataclasses.dataclass(frozen=True)
class WalkLog:
    """The simulated people, T steps at ``SIM_DT``.

    Attributes:
        expert: (T, 2) metres; expert_heading (T,) rad, along its motion (the path's when still).
        crowd: (T, N, 2) metres; crowd_valid (T, N) bool (False before a member appears).
        crowd_velocity: (T, N, 2) m/s.
    """

    expert: np.ndarray
    expert_heading: np.ndarray
    crowd: np.ndarray
    crowd_valid: np.ndarray
    crowd_velocity: np.ndarray


def _arc(path: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=-1))])


def _at(path: np.ndarray, arc: np.ndarray, s: float) -> np.ndarray:
    return np.array([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])])


def _project(path: np.ndarray, point: np.ndarray, arc: np.ndarray, near: float) -> float:
    """Arc length of the path point nearest ``point`` within 3 m of station ``near`` (no jumping back)."""
    window = np.flatnonzero((arc >= near - 0.5) & (arc <= near + 3.0))
    k = window[np.argmin(np.linalg.norm(path[window] - point, axis=-1))]
    return float(max(arc[k], near))


def repulsion(positions: np.ndarray, others: np.ndarray) -> np.ndarray:
    """(N, 2) m/s^2: the social repulsion on each person from every other (rows may coincide)."""
    if others.shape[0] == 0:
        return np.zeros_like(positions)
    offset = positions[:, None, :] - others[None, :, :]
    distance = np.linalg.norm(offset, axis=-1)
    same = distance < 1e-9  # a person does not push themself
    safe = np.where(same, 1.0, distance)
    magnitude = REPULSION_MPS2 * np.exp((2 * PERSON_RADIUS_M - safe) / REPULSION_RANGE_M)
    away = offset / safe[..., None]
    c, s = np.cos(np.radians(PASS_RIGHT_DEG)), np.sin(np.radians(PASS_RIGHT_DEG))
    turned = np.stack([c * away[..., 0] - s * away[..., 1], s * away[..., 0] + c * away[..., 1]], axis=-1)
    force = magnitude[..., None] * turned
    return np.where(same[..., None], 0.0, force).sum(axis=1)


def _crowd_step(scene: WalkScene, state: dict, expert_xy: np.ndarray) -> None:
    """Advance every crowd member one step (in place on ``state``)."""
    xy, vel, s, active = state["xy"], state["vel"], state["s"], state["active"]
    people = np.vstack([xy[active], scene.standing, expert_xy[None]])
    push = repulsion(xy, people)
    for i in np.flatnonzero(active):
        member, arc = scene.crowd[i], state["arcs"][i]
        s[i] = _project(member.path, xy[i], arc, s[i])
        goal = _at(member.path, arc, min(s[i] + LOOKAHEAD_M, arc[-1]))
        to_goal = goal - xy[i]
        gap = np.linalg.norm(to_goal)
        desired = member.speed * to_goal / gap if gap > 0.05 else np.zeros(2)
        accel = (desired - vel[i]) / RELAXATION_S + push[i]
        v = vel[i] + accel * SIM_DT
        speed = np.linalg.norm(v)
        if speed > MAX_SPEED_FACTOR * member.speed:
            v *= MAX_SPEED_FACTOR * member.speed / speed
        others = np.vstack([np.delete(xy, i, axis=0)[np.delete(active, i)], scene.standing, expert_xy[None]])
        for step_v in (v, _sidestep(xy[i], v, others)):
            moved = xy[i] + step_v * SIM_DT
            if _clear(moved, others) and scene.free.contains(shapely.Point(moved)):
                xy[i], vel[i] = moved, step_v
                break
        else:
            vel[i] = 0.0  # blocked by a wall or a person: stand this step


def _sidestep(position: np.ndarray, velocity: np.ndarray, people: np.ndarray) -> np.ndarray:
    """The velocity without its part toward the nearest person: slide past them instead of stopping."""
    if people.shape[0] == 0:
        return velocity
    offset = position - people[np.argmin(np.linalg.norm(people - position, axis=-1))]
    normal = offset / max(float(np.linalg.norm(offset)), 1e-9)
    return velocity - min(0.0, float(velocity @ normal)) * normal


def _clear(point: np.ndarray, people: np.ndarray) -> bool:
    """No one within ``CONTACT_M`` of ``point``."""
    return people.shape[0] == 0 or float(np.linalg.norm(people - point, axis=-1).min()) >= CONTACT_M


def _person_ahead(position: np.ndarray, direction: np.ndarray, people: np.ndarray) -> float:
    """Distance to the nearest person in front (within 60 degrees of the heading), inf if none."""
    if people.shape[0] == 0:
        return np.inf
    offset = people - position
    distance = np.linalg.norm(offset, axis=-1)
    ahead = (offset @ direction) > 0.5 * distance
    return float(distance[ahead].min()) if ahead.any() else np.inf


def _vehicle_blocks(scene: WalkScene, step: int, stretch: shapely.Geometry) -> bool:
    """Some vehicle is, or will be within the horizon at constant velocity, near the stretch."""
    vehicles = scene.vehicles
    live = np.flatnonzero(vehicles.valid[step])
    if live.size == 0:
        return False
    region = stretch.buffer(VEHICLE_MARGIN_M + PERSON_RADIUS_M)
    for dt in (0.0, VEHICLE_HORIZON_S / 2, VEHICLE_HORIZON_S):
        boxes = vehicles.boxes[step, live].copy()
        boxes[:, :2] += vehicles.velocity[step, live] * dt
        polygons = shapely.polygons(box_corners(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3], boxes[:, 4]))
        if shapely.intersects(region, polygons).any():
            return True
    return False


def _expert_speed(scene: WalkScene, state: dict, step: int, crowd_now: np.ndarray) -> float:
    """The expert's speed for this step: preferred, or less for people, red lights and vehicles."""
    path, arc, s = scene.expert.path, state["expert_arc"], state["expert_s"]
    if s >= arc[-1]:
        return 0.0
    here = _at(path, arc, s)
    direction = _at(path, arc, min(s + 0.5, arc[-1])) - here
    direction /= max(np.linalg.norm(direction), 1e-9)
    people = np.vstack([crowd_now, scene.standing])
    ahead = _person_ahead(here, direction, people)
    if ahead < YIELD_DISTANCE_M:
        return 0.0
    for k, (entry, _) in enumerate(state["crosswalk_spans"]):
        if s < entry <= s + CROSSWALK_STOP_M and scene.crosswalk_red[step, k]:
            return 0.0  # wait at the kerb for green
    stretch = shapely.LineString([_at(path, arc, min(s + d, arc[-1])) for d in (0.0, 1.0, 2.0, PATH_LOOKAHEAD_M)])
    if _vehicle_blocks(scene, step, stretch):
        return 0.0
    speed = scene.expert.speed
    return speed * 0.5 if ahead < SLOW_DISTANCE_M else speed


def crosswalk_spans(path: np.ndarray, crosswalks: tuple[shapely.Geometry, ...]) -> list[tuple[float, float]]:
    """For each crosswalk, the arc lengths where the path enters and leaves it ((inf, inf) if it never does)."""
    arc = _arc(path)
    spans = []
    for crosswalk in crosswalks:
        inside = np.flatnonzero(shapely.contains_xy(crosswalk, path[:, 0], path[:, 1]))
        spans.append((float(arc[inside[0]]), float(arc[inside[-1]])) if inside.size else (np.inf, np.inf))
    return spans


def simulate(scene: WalkScene) -> WalkLog:
    """Run the crowd and the expert over the scene's steps."""
    n = len(scene.crowd)
    state = {
        "xy": np.array([m.path[0] for m in scene.crowd]).reshape(n, 2),
        "vel": np.zeros((n, 2)),
        "s": np.zeros(n),
        "active": np.zeros(n, dtype=bool),
        "arcs": [_arc(m.path) for m in scene.crowd],
        "expert_arc": _arc(scene.expert.path),
        "expert_s": 0.0,
        "expert_v": 0.0,
        "crosswalk_spans": crosswalk_spans(scene.expert.path, scene.crosswalks),
    }
    out = {
        "expert": np.zeros((scene.num_steps, 2)),
        "crowd": np.zeros((scene.num_steps, n, 2)),
        "valid": np.zeros((scene.num_steps, n), bool),
        "vel": np.zeros((scene.num_steps, n, 2)),
    }
    for step in range(scene.num_steps):
        _record(scene, state, out, step)
        _advance(scene, state, step)
    return _log(scene, out)


def _record(scene: WalkScene, state: dict, out: dict, step: int) -> None:
    out["expert"][step] = _at(scene.expert.path, state["expert_arc"], state["expert_s"])
    for i, member in enumerate(scene.crowd):
        state["active"][i] |= step >= member.start_step
    out["crowd"][step] = state["xy"]
    out["valid"][step] = state["active"]
    out["vel"][step] = state["vel"] * state["active"][:, None]


def _advance(scene: WalkScene, state: dict, step: int) -> None:
    expert_xy = _at(scene.expert.path, state["expert_arc"], state["expert_s"])
    target = _expert_speed(scene, state, step, state["xy"][state["active"]])
    change = np.clip(target - state["expert_v"], -EXPERT_ACCEL_MPS2 * 3 * SIM_DT, EXPERT_ACCEL_MPS2 * SIM_DT)
    state["expert_v"] = max(0.0, state["expert_v"] + change)  # people stop faster than they start
    _crowd_step(scene, state, expert_xy)
    s_next = min(state["expert_s"] + state["expert_v"] * SIM_DT, state["expert_arc"][-1])
    people = np.vstack([state["xy"][state["active"]], scene.standing])
    if _clear(_at(scene.expert.path, state["expert_arc"], s_next), people):
        state["expert_s"] = s_next
    else:
        state["expert_v"] = 0.0  # someone stepped in the way: stop rather than touch them


def _log(scene: WalkScene, out: dict) -> WalkLog:
    expert = out["expert"]
    motion = np.diff(expert, axis=0, append=expert[-1:])
    heading = np.arctan2(motion[:, 1], motion[:, 0])
    still = np.linalg.norm(motion, axis=-1) < 1e-6
    # A still walker keeps the heading it last moved with (the path's start heading before moving).
    first = scene.expert.path[1] - scene.expert.path[0]
    last = float(np.arctan2(first[1], first[0]))
    for t in range(len(heading)):
        if still[t]:
            heading[t] = last
        last = heading[t]
    return WalkLog(expert, heading, out["crowd"], out["valid"], out["vel"])
