"""What a recording shows in Foxglove or Lichtblick: the ``scene`` frame, entities per tick, ego frames.

Everything here is presentation. The ``/rollout/*`` channels that readers and re-scoring use keep
world coordinates; only the Foxglove channels (``/map``, ``/scene``, ``/tf``, ``/tf/scene``) are
built here.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from metis_eval.recording.format import SCENE_FRAME
from scenarios import foxglove as fox
from scenarios.logs import Tracks
from scenarios.scenario import Scenario

PLAN_RGBA = (0.1, 0.9, 0.9, 0.95)
TRACKED_RGBA = (0.95, 0.3, 0.8, 0.8)
ROUTE_RGBA = (0.3, 0.9, 0.3, 0.35)
FOREVER = 0
"""A Foxglove entity lifetime of 0: visible until an entity with the same id replaces it."""


def scene_origin(scenario: Scenario) -> np.ndarray:
    """The ``scene`` frame's origin in ``world``: the ego's logged (x, y) at t0.

    A log without an ego state at t0 (no scene the rollout can drive) falls back to its first
    logged ego state, then to the world origin: the recorder must not fail where the rollout
    reports the problem itself.
    """
    valid = np.flatnonzero(scenario.ego.valid)
    index = scenario.current_index
    if not (0 <= index < len(scenario.ego.valid) and scenario.ego.valid[index]):
        index = int(valid[0]) if len(valid) else -1
    if index < 0:
        return np.zeros(2)
    return np.asarray(scenario.ego.states[index, :2], dtype=np.float64).copy()


def scene_transform(origin: np.ndarray) -> FrameTransform:
    """``scene -> world``: makes ``scene`` the root of the frame tree.

    Foxglove and Lichtblick open a 3D panel on the root frame with the most descendants when no
    REP-105 frame (``map``, ``odom``...) exists; with ``scene`` as the root that is the scene's
    neighbourhood rather than the map origin hundreds of metres away.
    """
    return FrameTransform(
        timestamp=fox.stamp(0),
        parent_frame_id=SCENE_FRAME,
        child_frame_id=fox.WORLD_FRAME,
        translation=Vector3(x=-float(origin[0]), y=-float(origin[1]), z=0.0),
        rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
    )


def in_scene_frame(update: SceneUpdate, origin: np.ndarray) -> SceneUpdate:
    """Re-express the world-frame entities of ``update`` in the ``scene`` frame (in place).

    Raises:
        ValueError: For a primitive kind this module does not draw (its pose would be left in ``world``).
    """
    dx, dy = float(origin[0]), float(origin[1])
    for entity in update.entities:
        if entity.frame_id != fox.WORLD_FRAME:
            raise ValueError(f"entity {entity.id!r}: expected frame {fox.WORLD_FRAME!r}, found {entity.frame_id!r}")
        _check_primitives(entity)
        entity.frame_id = SCENE_FRAME
        for cube in entity.cubes:
            cube.pose.position.x -= dx
            cube.pose.position.y -= dy
        for line in entity.lines:
            # moving the points, not the line's pose, keeps the coordinates a viewer shows small
            for point in line.points:
                point.x -= dx
                point.y -= dy
    return update


def _check_primitives(entity: SceneEntity) -> None:
    others = ("arrows", "spheres", "cylinders", "triangles", "texts", "models")
    found = [name for name in others if len(getattr(entity, name))]
    if found:
        raise ValueError(f"entity {entity.id!r}: cannot move {found} into the scene frame")
    for line in entity.lines:
        q, t = line.pose.orientation, line.pose.position
        if (q.x, q.y, q.z, abs(q.w)) not in ((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0)) or (t.x, t.y) != (0.0, 0.0):
            raise ValueError(f"entity {entity.id!r}: a line with a pose of its own cannot move into the scene frame")


def map_update(scenario: Scenario, origin: np.ndarray) -> SceneUpdate:
    """Lanes, areas, stop lines, crosswalks and the route, persistent, in the ``scene`` frame."""
    update = fox.map_scene_update(scenario.roadmap, 0)
    update.entities.append(fox.path_entity(scenario.route.centerline, 0, FOREVER, "route", ROUTE_RGBA))
    return in_scene_frame(update, origin)


def context_entities(scenario: Scenario, snapshot: Tracks, step: int, ns: int, lifetime_ns: int) -> list[SceneEntity]:
    """The agents and the lights at one tick (world frame)."""
    return [
        fox.boxes_entity(
            scenario.tracks,
            snapshot.x[:, 0],
            snapshot.y[:, 0],
            snapshot.heading[:, 0],
            snapshot.valid[:, 0],
            ns=ns,
            lifetime_ns=lifetime_ns,
        ),
        fox.lights_entity(scenario.roadmap, scenario.lights, min(step, scenario.num_steps - 1), ns, lifetime_ns),
    ]


def ego_entities(
    ego: np.ndarray, world_plan: np.ndarray, tracked: np.ndarray, ns: int, lifetime_ns: int, suffix: str = ""
) -> list[SceneEntity]:
    """The ego box, its plan (cyan) and the plan as tracked (magenta) at one tick (world frame)."""
    return [
        fox.ego_entity(ego, ns, lifetime_ns, f"ego{suffix}"),
        fox.path_entity(world_plan[:, :2], ns, lifetime_ns, f"plan{suffix}", PLAN_RGBA),
        fox.path_entity(tracked[:, :2], ns, lifetime_ns, f"tracked{suffix}", TRACKED_RGBA),
    ]


def ego_frame(key: str) -> str:
    """The ego's frame for a pseudo-mode frame key: ``ego`` in stage 1, ``ego/s2/<k>`` per stage-2 variant.

    The five stage-2 variants (and their previous frames) share timestamps; one ``ego`` frame
    would get five different transforms at one time.
    """
    if key in ("orig", "prev"):
        return fox.EGO_FRAME
    parts = key.split("/")
    if len(parts) not in (2, 3) or parts[0] != "s2" or not parts[1].isdigit() or parts[2:] not in ([], ["prev"]):
        raise ValueError(f"pseudo frame key: expected orig, prev, s2/<k> or s2/<k>/prev, found {key!r}")
    return f"{fox.EGO_FRAME}/s2/{parts[1]}"


def ego_transform(ego: np.ndarray, ns: int, child: str = fox.EGO_FRAME) -> FrameTransform:
    """``world -> child`` at the ego's rear axle."""
    transform = fox.ego_transform(ego, ns)
    transform.child_frame_id = child
    return transform


def group_lifetimes(times: Sequence[int]) -> list[int]:
    """Lifetimes that keep each of a channel's updates (at sorted ``times``) until the next; the last forever."""
    gaps = [b - a for a, b in itertools.pairwise(times)]
    if any(gap < 0 for gap in gaps):
        raise ValueError(f"update times must not decrease, found {list(times)}")
    return gaps + ([FOREVER] if times else [])
