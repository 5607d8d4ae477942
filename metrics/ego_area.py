"""Where the ego box is at each step: NAVSIM's ego-area flags (NAVSIM_SCORING.md 3.0).

All point-in-polygon tests are strict (a point on a boundary is outside), like shapely's
``within`` that NAVSIM uses.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from metrics.world import MapLayers, ego_centers, ego_corners


@dataclasses.dataclass(frozen=True)
class EgoArea:
    """Flags per (proposal, step), each (P, T) bool.

    Attributes:
        multiple_lanes: Corners in two or more lanes and no single lane holding all four.
        non_drivable: Some corner in no drivable polygon.
        off_route: The centre in no on-route lane (NAVSIM's ONCOMING_TRAFFIC).
        center_in_intersection: The centre inside an intersection polygon.
        rear_axle_in_intersection: The rear axle inside an intersection polygon.
    """

    multiple_lanes: np.ndarray
    non_drivable: np.ndarray
    off_route: np.ndarray
    center_in_intersection: np.ndarray
    rear_axle_in_intersection: np.ndarray


def points_within(points: np.ndarray, polygons: np.ndarray) -> np.ndarray:
    """(N, len(polygons)) bool: whether each point lies strictly inside each polygon.

    ``contains_xy`` on prepared polygons is the strict test NAVSIM's ``within`` query makes.
    """
    out = np.zeros((points.shape[0], len(polygons)), dtype=bool)
    if len(polygons) == 0:
        return out
    bounds = shapely.bounds(polygons)  # (K, 4); only points inside a polygon's box are tested
    for k, polygon in enumerate(polygons):
        x0, y0, x1, y1 = bounds[k]
        candidates = np.flatnonzero(
            (points[:, 0] > x0) & (points[:, 0] < x1) & (points[:, 1] > y0) & (points[:, 1] < y1)
        )
        if candidates.size:
            shapely.prepare(polygon)
            out[candidates, k] = shapely.contains_xy(polygon, points[candidates, 0], points[candidates, 1])
    return out


def compute_ego_area(states: np.ndarray, layers: MapLayers) -> EgoArea:
    """Ego-area flags for (P, T, 11) rear-axle states."""
    p, t = states.shape[:2]
    corners = ego_corners(states).reshape(-1, 2)  # (P*T*4, 2)
    n_lanes = len(layers.lanes)
    in_lane = points_within(corners, layers.lanes).reshape(p, t, 4, n_lanes)
    corners_per_lane = in_lane.sum(axis=2)  # (P, T, L)
    lanes_touched = (corners_per_lane > 0).sum(axis=2)
    multiple = (lanes_touched >= 2) & ~(corners_per_lane == 4).any(axis=2)
    in_drivable = points_within(corners, layers.drivable).any(axis=1).reshape(p, t, 4)
    non_drivable = ~in_drivable.all(axis=2)
    centers = ego_centers(states).reshape(-1, 2)
    center_lanes = points_within(centers, layers.lanes)
    off_route = ~(center_lanes & layers.lane_on_route[None]).any(axis=1).reshape(p, t)
    center_int = points_within(centers, layers.intersections).any(axis=1).reshape(p, t)
    axle_int = points_within(states[..., :2].reshape(-1, 2), layers.intersections).any(axis=1).reshape(p, t)
    return EgoArea(multiple, non_drivable, off_route, center_int, axle_int)
