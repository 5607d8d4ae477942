"""PDM-Closed's private observation: a constant-velocity forecast of the t0 objects and red lights.

NAVSIM_SCORING.md 11.4. Objects are ordered as NAVSIM's occupancy map holds them (static
objects, then vehicles, pedestrians and bicycles, each nearest first, then red lights), because
the lead search takes the first of equally near obstacles.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import shapely

from metrics.world import ego_polygon
from scenarios.geometry import box_corners, wrap_angle
from scenarios.logs import Tracks
from scenarios.types import EGO, SIM_DT, AgentType

FORECAST_RADIUS = 100.0  # m from the ego box centre
MAX_OBJECTS = {AgentType.VEHICLE: 50, AgentType.PEDESTRIAN: 25, AgentType.BICYCLE: 10, AgentType.STATIC: 50}
SAMPLE_EVERY = 2  # the forecast holds each 0.2 s sample for two steps
NUM_STEPS = 50  # steps 0 .. 50 (the 5 s output trajectory)


@dataclasses.dataclass(frozen=True, eq=False)
class Forecast:
    """Obstacles of PDM-Closed's world.

    Attributes:
        rows: (M,) agent row in the t0 frames of each object, -1 for a red light.
        kind: (M,) :class:`AgentType` of each object (red lights: STATIC).
        corners: (M, 4, 2) t0 box corners (red lights: unused).
        dxy: (M, 2) forecast velocity in m/s: speed along the box heading (or against it).
        speed: (M,) t0 speed magnitude in m/s.
        heading: (M,) t0 box heading in rad.
        red_polygons: Red on-route connector polygons, after the M - len(red) objects.
        collided: (M,) objects overlapping the ego at t0 (ignored by the lead search, NC and TTC).
    """

    rows: np.ndarray
    kind: np.ndarray
    corners: np.ndarray
    dxy: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    red_polygons: tuple[shapely.Geometry, ...]
    collided: np.ndarray

    @property
    def num_objects(self) -> int:
        """M."""
        return int(self.rows.shape[0])

    @property
    def is_red(self) -> np.ndarray:
        """(M,) whether an object is a red light."""
        return self.rows < 0

    @functools.cached_property
    def _samples(self) -> list[np.ndarray]:
        """Obstacle polygons at every 0.2 s sample, 0 .. 5 s (dynamic boxes translated, no rotation)."""
        red = np.array(self.red_polygons, dtype=object)
        out = []
        for sample in range(0, NUM_STEPS + 1, SAMPLE_EVERY):
            boxes = shapely.polygons(self.corners + self.dxy[:, None, :] * (sample * SIM_DT))
            out.append(np.concatenate([np.asarray(boxes, dtype=object).reshape(-1), red]))
        return out

    @functools.cached_property
    def _centroids(self) -> list[np.ndarray]:
        return [shapely.get_coordinates(shapely.centroid(p)) for p in self._samples]

    def polygons(self, step: int) -> np.ndarray:
        """(M,) obstacle polygons at ``step`` (the 0.2 s sample at or before it)."""
        return self._samples[step // SAMPLE_EVERY]

    def centroids(self, step: int) -> np.ndarray:
        """(M, 2) polygon centroids at ``step``."""
        return self._centroids[step // SAMPLE_EVERY]


def _order(frames: Tracks, center: np.ndarray) -> np.ndarray:
    """Rows of the t0 objects within the radius, in NAVSIM's occupancy-map order, capped per kind."""
    valid = np.flatnonzero(frames.valid[:, 0])
    dist = np.hypot(frames.x[valid, 0] - center[0], frames.y[valid, 0] - center[1])
    valid, dist = valid[dist <= FORECAST_RADIUS], dist[dist <= FORECAST_RADIUS]
    out = []
    for kind in (AgentType.STATIC, AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.BICYCLE):
        mine = frames.agent_type[valid] == kind
        order = np.argsort(dist[mine])
        out.append(valid[mine][order][: MAX_OBJECTS[kind]])
    return np.concatenate(out).astype(np.int64)


def forecast(frames: Tracks, ego_state: np.ndarray, red_polygons: list[shapely.Geometry]) -> Forecast:
    """PDM-Closed's forecast from the t0 objects (frame 0 of ``frames``) and the red on-route connectors."""
    c = EGO.rear_axle_to_center
    center = ego_state[:2] + c * np.array([np.cos(ego_state[2]), np.sin(ego_state[2])])
    rows = _order(frames, center)
    x, y, h = frames.x[rows, 0], frames.y[rows, 0], frames.heading[rows, 0]
    vx, vy = frames.vx[rows, 0], frames.vy[rows, 0]
    speed = np.hypot(vx, vy)
    forward = np.abs(wrap_angle(h - np.arctan2(vy, vx))) < np.pi / 2
    track_heading = np.where(forward, h, wrap_angle(h + np.pi))
    dynamic = frames.agent_type[rows] != AgentType.STATIC
    dxy = np.where(
        dynamic[:, None], np.stack([np.cos(track_heading), np.sin(track_heading)], axis=1) * speed[:, None], 0
    )
    corners = box_corners(x, y, h, frames.length[rows], frames.width[rows])
    n_red = len(red_polygons)
    out = Forecast(
        rows=np.concatenate([rows, np.full(n_red, -1, dtype=np.int64)]),
        kind=np.concatenate([frames.agent_type[rows], np.full(n_red, AgentType.STATIC, dtype=np.int8)]),
        corners=corners,
        dxy=dxy.reshape(-1, 2),
        speed=np.concatenate([speed, np.zeros(n_red)]),
        heading=np.concatenate([h, np.zeros(n_red)]),
        red_polygons=tuple(red_polygons),
        collided=np.zeros(len(rows) + n_red, dtype=bool),
    )
    return dataclasses.replace(out, collided=_collided(out, ego_state))


def _collided(fc: Forecast, ego_state: np.ndarray) -> np.ndarray:
    """Objects the ego box overlaps at t0; a red light only if the box lies entirely inside it."""
    ego = ego_polygon(ego_state[None])[0]
    polys = fc.polygons(0)
    hit = shapely.intersects(ego, polys) if len(polys) else np.zeros(0, dtype=bool)
    inside = shapely.within(ego, polys) if len(polys) else np.zeros(0, dtype=bool)
    return np.where(fc.is_red, hit & inside, hit)


def forecast_frames(fc: Forecast, frames: Tracks, num_frames: int) -> Tracks:
    """The forecast's non-collided boxes as scorer frames (held every 0.2 s), for PDM-Closed's own score."""
    keep = np.flatnonzero(~fc.collided & ~fc.is_red)
    rows = fc.rows[keep]
    t = (np.arange(num_frames) // SAMPLE_EVERY) * SAMPLE_EVERY * SIM_DT
    cx, cy = frames.x[rows, :1], frames.y[rows, :1]
    return Tracks(
        ids=frames.ids[rows],
        agent_type=frames.agent_type[rows],
        length=frames.length[rows],
        width=frames.width[rows],
        x=cx + fc.dxy[keep, :1] * t,
        y=cy + fc.dxy[keep, 1:] * t,
        heading=np.repeat(frames.heading[rows, :1], num_frames, axis=1),
        vx=np.repeat(frames.vx[rows, :1], num_frames, axis=1),
        vy=np.repeat(frames.vy[rows, :1], num_frames, axis=1),
        valid=np.ones((len(rows), num_frames), dtype=bool),
    )
