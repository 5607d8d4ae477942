"""Where the ego box is at each step: NAVSIM's ego-area flags (NAVSIM_SCORING.md 3.0).

All point-in-polygon tests are strict (a point on a boundary is outside), like shapely's
``within`` that NAVSIM uses.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from metrics.world import ScoringWorld, ego_centers, ego_corners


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

    ``contains_xy`` on prepared polygons is the strict test NAVSIM's ``within`` query makes. Only
    the (point, polygon) pairs whose point lies inside the polygon's box are tested, all in one
    vectorised call (a loop over polygons cost more in Python than the tests themselves).
    """
    out = np.zeros((points.shape[0], len(polygons)), dtype=bool)
    if len(polygons) == 0 or points.shape[0] == 0:
        return out
    bounds = shapely.bounds(polygons)  # (K, 4)
    x, y = points[:, 0:1], points[:, 1:2]  # (N, 1) against (K,)
    in_box = (x > bounds[:, 0]) & (x < bounds[:, 2]) & (y > bounds[:, 1]) & (y < bounds[:, 3])
    rows, cols = np.nonzero(in_box)
    if rows.size:
        shapely.prepare(polygons)  # a no-op for polygons already prepared
        out[rows, cols] = shapely.contains_xy(polygons[cols], points[rows, 0], points[rows, 1])
    return out


def compute_ego_area(states: np.ndarray, world: ScoringWorld) -> EgoArea:
    """Ego-area flags for (P, T, 11) rear-axle states, each proposal against its own world's view.

    Every point is tested once against every polygon of the map; each world's view then keeps
    the polygons of its own drivable map.
    """
    p, t = states.shape[:2]
    layers, view = world.layers, world.view.take(world.worlds(p))  # (P, ...) selections
    corners = ego_corners(states).reshape(-1, 2)  # (P*T*4, 2)
    in_lane = points_within(corners, layers.lanes).reshape(p, t, 4, -1) & view.lane_active[:, None, None, :]
    corners_per_lane = in_lane.sum(axis=2)  # (P, T, L)
    lanes_touched = (corners_per_lane > 0).sum(axis=2)
    multiple = (lanes_touched >= 2) & ~(corners_per_lane == 4).any(axis=2)
    in_drivable = points_within(corners, layers.drivable).reshape(p, t, 4, -1) & view.drivable_active[:, None, None, :]
    non_drivable = ~in_drivable.any(axis=3).all(axis=2)
    centers = ego_centers(states).reshape(-1, 2)
    on_route = (view.lane_active & view.lane_on_route)[:, None, :]
    center_lanes = points_within(centers, layers.lanes).reshape(p, t, -1)
    off_route = ~(center_lanes & on_route).any(axis=2)
    intersections = view.intersection_active[:, None, :]
    center_int = (points_within(centers, layers.intersections).reshape(p, t, -1) & intersections).any(axis=2)
    axle = states[..., :2].reshape(-1, 2)
    axle_int = (points_within(axle, layers.intersections).reshape(p, t, -1) & intersections).any(axis=2)
    return EgoArea(multiple, non_drivable, off_route, center_int, axle_int)
