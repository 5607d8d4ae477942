"""Foxglove message builders shared by scenario logs and rollout recordings.

Frames: ``world`` is the map frame; ``ego`` is the rear axle of the ego (x forward, y left).
Everything is drawn in ``world`` so a file plays in Foxglove or Lichtblick without setup.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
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
from scenarios.types import EGO, AgentType, LightState

WORLD_FRAME = "world"
EGO_FRAME = "ego"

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
    return CubePrimitive(
        pose=yaw_pose(x, y, height / 2, heading),
        size=Vector3(x=float(length), y=float(width), z=float(height)),
        color=color(rgba),
    )


def agents_entity(tracks: Tracks, step: int, ns: int, lifetime_ns: int) -> SceneEntity:
    """All valid background agents at logged ``step`` as cubes in one entity."""
    column = (tracks.x[:, step], tracks.y[:, step], tracks.heading[:, step], tracks.valid[:, step])
    return boxes_entity(tracks, *column, ns=ns, lifetime_ns=lifetime_ns)


def boxes_entity(
    tracks: Tracks, x: np.ndarray, y: np.ndarray, heading: np.ndarray, valid: np.ndarray, *, ns: int, lifetime_ns: int
) -> SceneEntity:
    """Agents at given (A,) states (rows follow ``tracks``; e.g. a simulated snapshot) as cubes."""
    cubes = []
    for i in np.flatnonzero(valid):
        kind = AgentType(int(tracks.agent_type[i]))
        cubes.append(
            box_cube(x[i], y[i], heading[i], tracks.length[i], tracks.width[i], AGENT_HEIGHTS[kind], AGENT_COLORS[kind])
        )
    return SceneEntity(
        timestamp=stamp(ns), frame_id=WORLD_FRAME, id="agents", lifetime=_duration(lifetime_ns), cubes=cubes
    )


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


def lights_entity(roadmap: RoadMap, lights: TrafficLights, step: int, ns: int, lifetime_ns: int) -> SceneEntity:
    """Stop lines coloured by their light group's state at ``step``."""
    lines = [
        polyline(line.points, LIGHT_COLORS[lights.state_of(line.light_group, step)], 0.5, z=0.05)
        for line in roadmap.stop_lines
    ]
    return SceneEntity(
        timestamp=stamp(ns), frame_id=WORLD_FRAME, id="lights", lifetime=_duration(lifetime_ns), lines=lines
    )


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


def _duration(ns: int):
    from google.protobuf.duration_pb2 import Duration

    d = Duration()
    d.FromNanoseconds(int(ns))
    return d
