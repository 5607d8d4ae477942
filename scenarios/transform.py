"""Rigid transforms of whole scenarios (for invariance tests and map re-use)."""

from __future__ import annotations

import dataclasses

import numpy as np

from scenarios.geometry import wrap_angle
from scenarios.logs import EgoLog, Tracks
from scenarios.roadmap import Crosswalk, LaneShape, MapArea, RoadLine, RoadMap, StopLine, Walkway
from scenarios.scenario import Route, Scenario, Stage2Variant


@dataclasses.dataclass(frozen=True)
class Rigid:
    """x -> R(angle) x + offset."""

    angle: float
    offset: tuple[float, float]

    def points(self, p: np.ndarray) -> np.ndarray:
        """Transform (..., 2) points."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        out = np.empty_like(np.asarray(p, dtype=np.float64))
        out[..., 0] = c * p[..., 0] - s * p[..., 1] + self.offset[0]
        out[..., 1] = s * p[..., 0] + c * p[..., 1] + self.offset[1]
        return out

    def vectors(self, v: np.ndarray) -> np.ndarray:
        """Rotate (..., 2) vectors."""
        return Rigid(self.angle, (0.0, 0.0)).points(v)

    def headings(self, h: np.ndarray) -> np.ndarray:
        """Rotate headings, wrapped to (-pi, pi]."""
        return wrap_angle(np.asarray(h) + self.angle)


def _shape(shape: LaneShape, t: Rigid) -> LaneShape:
    p = shape.params
    if shape.kind in ("straight", "sine"):
        a, b = t.points(np.array(p[0:2])), t.points(np.array(p[2:4]))
        return LaneShape(shape.kind, (*map(float, a), *map(float, b), *p[4:]))
    if shape.kind == "circular":
        c = t.points(np.array(p[0:2]))
        return LaneShape("circular", (float(c[0]), float(c[1]), p[2], p[3] + t.angle, p[4] + t.angle, p[5]))
    return shape


def transform_map(roadmap: RoadMap, t: Rigid) -> RoadMap:
    """The map moved rigidly."""
    lanes = tuple(
        dataclasses.replace(
            lane,
            centerline=t.points(lane.centerline),
            left_boundary=t.points(lane.left_boundary),
            right_boundary=t.points(lane.right_boundary),
            shape=_shape(lane.shape, t),
        )
        for lane in roadmap.lanes
    )
    return RoadMap(
        lanes=lanes,
        areas=tuple(MapArea(a.id, a.layer, t.points(a.polygon)) for a in roadmap.areas),
        stop_lines=tuple(StopLine(s.id, s.light_group, s.lane_id, t.points(s.points), s.s) for s in roadmap.stop_lines),
        crosswalks=tuple(Crosswalk(c.id, t.points(c.polygon)) for c in roadmap.crosswalks),
        walkways=tuple(Walkway(w.id, t.points(w.polygon)) for w in roadmap.walkways),
        road_lines=tuple(RoadLine(r.id, r.kind, t.points(r.points)) for r in roadmap.road_lines),
    )


def transform_scenario(scenario: Scenario, angle: float, offset: tuple[float, float]) -> Scenario:
    """The whole scene moved rigidly; ego-frame quantities (speeds, accelerations) are unchanged."""
    t = Rigid(angle, offset)
    tracks = scenario.tracks
    xy = t.points(np.stack([tracks.x, tracks.y], axis=-1))
    vel = t.vectors(np.stack([tracks.vx, tracks.vy], axis=-1))
    valid = tracks.valid
    moved_tracks = Tracks(
        ids=tracks.ids,
        agent_type=tracks.agent_type,
        length=tracks.length,
        width=tracks.width,
        x=np.where(valid, xy[..., 0], 0.0),
        y=np.where(valid, xy[..., 1], 0.0),
        heading=np.where(valid, t.headings(tracks.heading), 0.0),
        vx=np.where(valid, vel[..., 0], 0.0),
        vy=np.where(valid, vel[..., 1], 0.0),
        valid=valid,
    )
    return dataclasses.replace(
        scenario,
        roadmap=transform_map(scenario.roadmap, t),
        ego=EgoLog(_states(scenario.ego.states, t, scenario.ego.valid), scenario.ego.valid),
        tracks=moved_tracks,
        route=Route(scenario.route.roadblock_ids, scenario.route.lane_ids, t.points(scenario.route.centerline)),
        variants=tuple(
            Stage2Variant(v.id, v.start_index, _states(v.ego_state[None], t, np.array([True]))[0])
            for v in scenario.variants
        ),
    )


def _states(states: np.ndarray, t: Rigid, valid: np.ndarray) -> np.ndarray:
    out = states.copy()
    out[:, :2] = t.points(states[:, :2])
    out[:, 2] = t.headings(states[:, 2])
    return np.where(valid[:, None], out, 0.0)
