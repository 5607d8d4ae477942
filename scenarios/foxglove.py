"""Foxglove message builders shared by scenario logs and rollout recordings.

Frames: ``world`` is the map frame; ``ego`` is the rear axle of the ego (x forward, y left);
``scene`` (:data:`SCENE_FRAME`) has its origin at the ego's logged position at t0 and the axes
of ``world``. Builders here draw in ``world``; files re-express their entities in ``scene``
(:func:`in_scene_frame`) and publish ``scene -> world`` once (:func:`scene_transform`), so
``scene`` is the root of the frame tree and a viewer opens on the scene, not on a map origin
hundreds of metres away.

A walking scene's ego is a person: :func:`walker_entity` (a person-sized box, ``WALKER_SIZE_M``)
and :func:`target_entity` (a marker where it is asked to go) draw it in every file that shows a
walk; :mod:`scenarios.plotting` uses the same sizes for pictures.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp

from scenarios.logs import Tracks, TrafficLights
from scenarios.roadmap import RoadMap
from scenarios.scenario import Scenario
from scenarios.types import EGO, AgentType, LightState

WORLD_FRAME = "world"
EGO_FRAME = "ego"
SCENE_FRAME = "scene"
"""The frame entities are drawn in: origin at the ego's logged position at t0, axes as ``world``."""
WALKER_SIZE_M = (0.5, 0.6, 1.75)
"""Length, width and height of a walking scene's walker (its box in Foxglove, its footprint in pictures)."""
WALKER_RGBA = (0.95, 0.55, 0.1, 1.0)
TARGET_RGBA = (0.42, 0.05, 0.68, 0.95)
TARGET_DISC_M = 1.0
"""Diameter of the target's ground disc (a 2.2 m pole stands on it, visible above the crowd)."""
_TARGET_POLE_M = (0.12, 2.2)

AGENT_COLORS = {
    AgentType.VEHICLE: (0.2, 0.45, 0.9, 0.9),
    AgentType.PEDESTRIAN: (0.95, 0.6, 0.1, 0.95),
    AgentType.BICYCLE: (0.6, 0.3, 0.85, 0.9),
    AgentType.STATIC: (0.55, 0.55, 0.55, 0.95),
}
AGENT_HEIGHTS = {AgentType.VEHICLE: 1.6, AgentType.PEDESTRIAN: 1.75, AgentType.BICYCLE: 1.5, AgentType.STATIC: 1.0}
EGO_COLOR = (0.95, 0.85, 0.1, 0.95)
LIGHT_COLORS = {
    LightState.GREEN: (0.1, 0.85, 0.2, 1.0),
    LightState.YELLOW: (0.95, 0.8, 0.1, 1.0),
    LightState.RED: (0.9, 0.1, 0.1, 1.0),
    LightState.UNKNOWN: (0.5, 0.5, 0.5, 1.0),
}


def stamp(ns: int) -> Timestamp:
    """A protobuf timestamp from integer nanoseconds."""
    ts = Timestamp()
    ts.FromNanoseconds(int(ns))
    return ts


def color(rgba: Sequence[float]) -> Color:
    """A Foxglove colour from (r, g, b, a) in [0, 1]."""
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def yaw_pose(x: float, y: float, z: float, yaw: float) -> Pose:
    """A pose with a rotation about +z only."""
    return Pose(
        position=Vector3(x=float(x), y=float(y), z=float(z)),
        orientation=Quaternion(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))),
    )


def polyline(points: np.ndarray, rgba: Sequence[float], thickness: float = 0.15, z: float = 0.0) -> LinePrimitive:
    """A line strip through (N, 2) points at height ``z``."""
    return LinePrimitive(
        type=LinePrimitive.LINE_STRIP,
        pose=yaw_pose(0, 0, 0, 0),
        thickness=thickness,
        color=color(rgba),
        points=[Point3(x=float(px), y=float(py), z=z) for px, py in points],
    )


def map_scene_update(roadmap: RoadMap, ns: int) -> SceneUpdate:
    """Lanes, drivable areas, stop lines and crosswalks as persistent entities (lifetime 0)."""
    entities = [
        SceneEntity(
            timestamp=stamp(ns),
            frame_id=WORLD_FRAME,
            id=f"area/{area.id}",
            lines=[polyline(np.vstack([area.polygon, area.polygon[:1]]), (0.35, 0.35, 0.4, 0.8), 0.1)],
        )
        for area in roadmap.areas
    ]
    for lane in roadmap.lanes:
        lines = [
            polyline(lane.left_boundary, (0.85, 0.85, 0.85, 0.7), 0.12),
            polyline(lane.right_boundary, (0.85, 0.85, 0.85, 0.7), 0.12),
            polyline(lane.centerline, (0.4, 0.6, 0.9, 0.35), 0.06),
        ]
        entities.append(SceneEntity(timestamp=stamp(ns), frame_id=WORLD_FRAME, id=f"lane/{lane.id}", lines=lines))
    for line in roadmap.stop_lines:
        entities.append(
            SceneEntity(
                timestamp=stamp(ns),
                frame_id=WORLD_FRAME,
                id=f"stop/{line.id}",
                lines=[polyline(line.points, (1, 1, 1, 0.9), 0.4)],
            )
        )
    for walk in roadmap.crosswalks:
        ring = np.vstack([walk.polygon, walk.polygon[:1]])
        entities.append(
            SceneEntity(
                timestamp=stamp(ns),
                frame_id=WORLD_FRAME,
                id=f"crosswalk/{walk.id}",
                lines=[polyline(ring, (1, 1, 1, 0.6), 0.2)],
            )
        )
    return SceneUpdate(entities=entities + _imported_entities(roadmap, ns))


def _imported_entities(roadmap: RoadMap, ns: int) -> list[SceneEntity]:
    """Walkways and painted road lines (imported maps only; yellow lines drawn yellow)."""
    entities = [
        SceneEntity(
            timestamp=stamp(ns),
            frame_id=WORLD_FRAME,
            id=f"walkway/{walk.id}",
            lines=[polyline(np.vstack([walk.polygon, walk.polygon[:1]]), (0.6, 0.7, 0.55, 0.6), 0.1)],
        )
        for walk in roadmap.walkways
    ]
    for line in roadmap.road_lines:
        rgba = (0.95, 0.8, 0.2, 0.9) if "yellow" in line.kind else (1, 1, 1, 0.9)
        entities.append(
            SceneEntity(
                timestamp=stamp(ns),
                frame_id=WORLD_FRAME,
                id=f"line/{line.id}",
                lines=[polyline(line.points, rgba, 0.15)],
            )
        )
    return entities


def box_cube(
    x: float, y: float, heading: float, length: float, width: float, height: float, rgba: Sequence[float]
) -> CubePrimitive:
    """A box resting on the ground, centred at (x, y)."""
    cube = CubePrimitive()
    half = heading / 2
    _fill_box(
        cube,
        float(x),
        float(y),
        float(np.sin(half)),
        float(np.cos(half)),
        float(length),
        float(width),
        float(height),
        rgba,
    )
    return cube


def agents_entity(tracks: Tracks, step: int, ns: int, lifetime_ns: int) -> SceneEntity:
    """All valid background agents at logged ``step`` as cubes in one entity."""
    column = (tracks.x[:, step], tracks.y[:, step], tracks.heading[:, step], tracks.valid[:, step])
    return boxes_entity(tracks, *column, ns=ns, lifetime_ns=lifetime_ns)


def boxes_entity(
    tracks: Tracks, x: np.ndarray, y: np.ndarray, heading: np.ndarray, valid: np.ndarray, *, ns: int, lifetime_ns: int
) -> SceneEntity:
    """Agents at given (A,) states (rows follow ``tracks``; e.g. a simulated snapshot) as cubes."""
    entity = SceneEntity(timestamp=stamp(ns), frame_id=WORLD_FRAME, id="agents", lifetime=_duration(lifetime_ns))
    rows = np.flatnonzero(valid)
    half = heading[rows] / 2
    # Whole columns at once (a recording writes this entity at every step, a scene file at every
    # log step): the same floats as box_cube's per-agent arithmetic.
    columns = (x[rows], y[rows], np.sin(half), np.cos(half), tracks.length[rows], tracks.width[rows])
    for code, *values in zip(tracks.agent_type[rows].tolist(), *(c.tolist() for c in columns), strict=True):
        kind = AgentType(code)
        _fill_box(entity.cubes.add(), *values, AGENT_HEIGHTS[kind], AGENT_COLORS[kind])
    return entity


def _fill_box(
    cube: CubePrimitive,
    x: float,
    y: float,
    qz: float,
    qw: float,
    length: float,
    width: float,
    height: float,
    rgba: Sequence[float],
) -> None:
    """A box resting on the ground at (x, y), written into ``cube``; (qz, qw) its heading's half-angle sine, cosine.

    Filled in place rather than built from nested messages (a recording writes the agents'
    boxes at every step): the same bytes, about half the time.
    """
    position, orientation, size = cube.pose.position, cube.pose.orientation, cube.size
    position.x, position.y, position.z = x, y, height / 2
    orientation.x, orientation.y, orientation.z, orientation.w = 0.0, 0.0, qz, qw
    size.x, size.y, size.z = length, width, height
    cube.color.r, cube.color.g, cube.color.b, cube.color.a = rgba


def cubes_entity(cubes: list[CubePrimitive], ns: int, lifetime_ns: int, entity_id: str) -> SceneEntity:
    """Cubes as one entity (e.g. a walker)."""
    return SceneEntity(
        timestamp=stamp(ns), frame_id=WORLD_FRAME, id=entity_id, lifetime=_duration(lifetime_ns), cubes=cubes
    )


def ego_entity(state: np.ndarray, ns: int, lifetime_ns: int, entity_id: str = "ego") -> SceneEntity:
    """The ego box from a rear-axle state (11,)."""
    c = EGO.rear_axle_to_center
    x = state[0] + c * np.cos(state[2])
    y = state[1] + c * np.sin(state[2])
    cube = box_cube(x, y, state[2], EGO.length, EGO.width, 1.7, EGO_COLOR)
    return SceneEntity(
        timestamp=stamp(ns), frame_id=WORLD_FRAME, id=entity_id, lifetime=_duration(lifetime_ns), cubes=[cube]
    )


def walker_entity(pose: np.ndarray, ns: int, lifetime_ns: int, entity_id: str = "walker") -> SceneEntity:
    """A walker as a person-sized box (``WALKER_SIZE_M``) centred at its (x, y, heading) ``pose``.

    A walking scene's ego state is the walker's own position, not a rear axle: no offset.
    """
    length, width, height = WALKER_SIZE_M
    cube = box_cube(pose[0], pose[1], pose[2], length, width, height, WALKER_RGBA)
    return cubes_entity([cube], ns, lifetime_ns, entity_id)


def target_entity(target: np.ndarray, ns: int, lifetime_ns: int, entity_id: str = "target") -> SceneEntity:
    """A walk's target (world (x, y)) as a marker: a disc on the ground and a pole standing on it."""
    x, y = float(target[0]), float(target[1])
    disc = CylinderPrimitive(
        pose=yaw_pose(x, y, 0.025, 0.0),
        size=Vector3(x=TARGET_DISC_M, y=TARGET_DISC_M, z=0.05),
        bottom_scale=1.0,
        top_scale=1.0,
        color=color(TARGET_RGBA),
    )
    thickness, height = _TARGET_POLE_M
    pole = CylinderPrimitive(
        pose=yaw_pose(x, y, height / 2, 0.0),
        size=Vector3(x=thickness, y=thickness, z=height),
        bottom_scale=1.0,
        top_scale=1.0,
        color=color(TARGET_RGBA),
    )
    return SceneEntity(
        timestamp=stamp(ns),
        frame_id=WORLD_FRAME,
        id=entity_id,
        lifetime=_duration(lifetime_ns),
        cylinders=[disc, pole],
    )


def lights_entity(roadmap: RoadMap, lights: TrafficLights, step: int, ns: int, lifetime_ns: int) -> SceneEntity:
    """Stop lines coloured by their light group's state at ``step``."""
    lines = [
        polyline(line.points, LIGHT_COLORS[lights.state_of(line.light_group, step)], 0.5, z=0.05)
        for line in roadmap.stop_lines
    ]
    return SceneEntity(
        timestamp=stamp(ns), frame_id=WORLD_FRAME, id="lights", lifetime=_duration(lifetime_ns), lines=lines
    )


def log_step_entities(scenario: Scenario, step: int, ns: int, lifetime_ns: int) -> list[SceneEntity]:
    """What the log holds at ``step`` (world frame): agents, lights, and the ego where it is valid.

    A walking scene's ego is its walker (a person, id ``walker``) with its target; a driving
    scene's is the vehicle box (id ``ego``).
    """
    entities = [
        agents_entity(scenario.tracks, step, ns, lifetime_ns),
        lights_entity(scenario.roadmap, scenario.lights, step, ns, lifetime_ns),
    ]
    state = scenario.ego.states[step]
    if scenario.walk is not None:
        if scenario.ego.valid[step]:
            entities.append(walker_entity(state, ns, lifetime_ns))
        entities.append(target_entity(scenario.walk.target, ns, lifetime_ns))
    elif scenario.ego.valid[step]:
        entities.append(ego_entity(state, ns, lifetime_ns))
    return entities


def path_entity(points: np.ndarray, ns: int, lifetime_ns: int, entity_id: str, rgba: Sequence[float]) -> SceneEntity:
    """A polyline (e.g. a plan or the route) as an entity."""
    return SceneEntity(
        timestamp=stamp(ns),
        frame_id=WORLD_FRAME,
        id=entity_id,
        lifetime=_duration(lifetime_ns),
        lines=[polyline(points, rgba, 0.25, z=0.1)],
    )


def ego_transform(state: np.ndarray, ns: int) -> FrameTransform:
    """Transform from ``world`` to the ego rear-axle frame."""
    return FrameTransform(
        timestamp=stamp(ns),
        parent_frame_id=WORLD_FRAME,
        child_frame_id=EGO_FRAME,
        translation=Vector3(x=float(state[0]), y=float(state[1]), z=0.0),
        rotation=Quaternion(x=0.0, y=0.0, z=float(np.sin(state[2] / 2)), w=float(np.cos(state[2] / 2))),
    )


def restamped(update: SceneUpdate, ns: int, lifetime_ns: int) -> SceneUpdate:
    """A copy of ``update`` whose entities are stamped ``ns`` and live ``lifetime_ns`` (0: until replaced)."""
    copy = SceneUpdate()
    copy.CopyFrom(update)
    for entity in copy.entities:
        entity.timestamp.CopyFrom(stamp(ns))
        entity.lifetime.CopyFrom(_duration(lifetime_ns))
    return copy


def scene_origin(scenario: Scenario) -> np.ndarray:
    """The ``scene`` frame's origin in ``world``: the ego's logged (x, y) at t0.

    A log without an ego state at t0 falls back to its first logged ego state, then to the
    world origin: drawing must not fail where validation or the rollout reports the problem.
    """
    valid = np.flatnonzero(scenario.ego.valid)
    index = scenario.current_index
    if not (0 <= index < len(scenario.ego.valid) and scenario.ego.valid[index]):
        index = int(valid[0]) if len(valid) else -1
    if index < 0:
        return np.zeros(2)
    return np.asarray(scenario.ego.states[index, :2], dtype=np.float64).copy()


def scene_transform(origin: np.ndarray, ns: int = 0) -> FrameTransform:
    """``scene -> world``: makes ``scene`` the root of the frame tree.

    Foxglove and Lichtblick open a 3D panel on the root frame with the most descendants when no
    REP-105 frame (``map``, ``odom``...) exists; with ``scene`` as the root that is the scene's
    neighbourhood rather than the map origin hundreds of metres away.
    """
    return FrameTransform(
        timestamp=stamp(ns),
        parent_frame_id=SCENE_FRAME,
        child_frame_id=WORLD_FRAME,
        translation=Vector3(x=-float(origin[0]), y=-float(origin[1]), z=0.0),
        rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
    )


_POSED = ("cubes", "cylinders", "spheres")
"""Primitives placed by their own pose (moved by moving the pose); lines are moved point by point."""


def in_scene_frame(update: SceneUpdate, origin: np.ndarray) -> SceneUpdate:
    """Re-express the world-frame entities of ``update`` in the ``scene`` frame (in place).

    Raises:
        ValueError: For a primitive kind this module does not draw (its pose would be left in ``world``).
    """
    dx, dy = float(origin[0]), float(origin[1])
    for entity in update.entities:
        if entity.frame_id != WORLD_FRAME:
            raise ValueError(f"entity {entity.id!r}: expected frame {WORLD_FRAME!r}, found {entity.frame_id!r}")
        _check_primitives(entity)
        entity.frame_id = SCENE_FRAME
        for primitive in (p for kind in _POSED for p in getattr(entity, kind)):
            primitive.pose.position.x -= dx
            primitive.pose.position.y -= dy
        for line in entity.lines:
            # moving the points, not the line's pose, keeps the coordinates a viewer shows small
            for point in line.points:
                point.x -= dx
                point.y -= dy
    return update


def _check_primitives(entity: SceneEntity) -> None:
    others = ("arrows", "triangles", "texts", "models")
    found = [name for name in others if len(getattr(entity, name))]
    if found:
        raise ValueError(f"entity {entity.id!r}: cannot move {found} into the scene frame")
    for line in entity.lines:
        q, t = line.pose.orientation, line.pose.position
        if (q.x, q.y, q.z, abs(q.w)) not in ((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0)) or (t.x, t.y) != (0.0, 0.0):
            raise ValueError(f"entity {entity.id!r}: a line with a pose of its own cannot move into the scene frame")


def _duration(ns: int):
    from google.protobuf.duration_pb2 import Duration

    d = Duration()
    d.FromNanoseconds(int(ns))
    return d
