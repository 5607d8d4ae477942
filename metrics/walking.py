"""Closed-loop walking scores, beyond CityWalker's open loop: did the walker get there, safely?

Pure functions over a walked trajectory sampled at a fixed period, each testable on hand-built
geometry; ``walk_outcome`` gathers them into one typed outcome per rollout.

Conventions: the walker is a disc of ``radius`` metres (0.3 m, a shoulder half-width); other
people are discs; vehicles and static obstacles are oriented boxes. Contact is strict overlap
(touching is not a collision). A walker "crosses on red" when it steps into a crosswalk whose
pedestrian light is red at that step; being on a crosswalk when the light turns red is not an
offence (the walker should finish crossing).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from scenarios.walking.samples import ARRIVAL_RADIUS_M  # one arrival radius for samples and scores

WALKER_RADIUS_M = 0.3


def _positions(positions: np.ndarray) -> np.ndarray:
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions: expected shape (T, 2) in metres, got {positions.shape}")
    return positions


def arrival_step(positions: np.ndarray, target: np.ndarray, radius: float = ARRIVAL_RADIUS_M) -> int | None:
    """The first step at which the walker is within ``radius`` metres of the target, or None.

    Args:
        positions: (T, 2) walker positions, metres.
        target: (2,) target position, metres.
        radius: arrival radius, metres.
    """
    distance = np.linalg.norm(_positions(positions) - np.asarray(target, dtype=np.float64), axis=-1)
    hits = np.flatnonzero(distance <= radius)
    return int(hits[0]) if hits.size else None


def disc_hits_discs(
    positions: np.ndarray, others: np.ndarray, other_radii: np.ndarray, valid: np.ndarray, radius: float
) -> np.ndarray:
    """(T,) bool: the walker's disc overlaps some valid other disc at each step.

    Args:
        positions: (T, 2) walker positions.
        others: (T, N, 2) other people's positions.
        other_radii: (N,) their radii, metres.
        valid: (T, N) bool, whether each other is present at each step.
        radius: the walker's radius, metres.
    """
    gap = np.linalg.norm(others - _positions(positions)[:, None, :], axis=-1) - (radius + np.asarray(other_radii))
    return ((gap < 0.0) & np.asarray(valid, dtype=bool)).any(axis=-1)


def disc_hits_boxes(positions: np.ndarray, boxes: np.ndarray, valid: np.ndarray, radius: float) -> np.ndarray:
    """(T,) bool: the walker's disc overlaps some valid oriented box at each step.

    Args:
        positions: (T, 2) walker positions.
        boxes: (T, N, 5) boxes as (x, y, heading, length, width): centre in metres, heading in
            radians, full length and width in metres.
        valid: (T, N) bool.
        radius: the walker's radius, metres.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    offset = _positions(positions)[:, None, :] - boxes[..., :2]
    cos, sin = np.cos(boxes[..., 2]), np.sin(boxes[..., 2])
    local = np.stack([cos * offset[..., 0] + sin * offset[..., 1], -sin * offset[..., 0] + cos * offset[..., 1]], -1)
    half = boxes[..., 3:5] / 2.0
    outside = np.maximum(np.abs(local) - half, 0.0)  # distance from the point to the box, per axis
    return ((np.linalg.norm(outside, axis=-1) < radius) & np.asarray(valid, dtype=bool)).any(axis=-1)


def outside_walkable(positions: np.ndarray, walkable: shapely.Geometry) -> np.ndarray:
    """(T,) bool: the walker's centre lies outside the walkable area (boundary counts inside)."""
    positions = _positions(positions)
    return ~shapely.intersects_xy(walkable, positions[:, 0], positions[:, 1])


def red_entries(positions: np.ndarray, crosswalks: list[shapely.Geometry], red: np.ndarray) -> np.ndarray:
    """(T,) bool: the walker steps into a crosswalk whose pedestrian light is red at that step.

    Args:
        positions: (T, 2) walker positions.
        crosswalks: K crosswalk polygons.
        red: (T, K) bool, whether each crosswalk's pedestrian light is red at each step.
    """
    positions = _positions(positions)
    if not crosswalks:
        return np.zeros(positions.shape[0], dtype=bool)
    inside = np.stack([shapely.contains_xy(c, positions[:, 0], positions[:, 1]) for c in crosswalks], axis=-1)
    entered = inside & ~np.vstack([np.zeros((1, inside.shape[1]), dtype=bool), inside[:-1]])
    return (entered & np.asarray(red, dtype=bool)).any(axis=-1)


def _first(flags: np.ndarray) -> int | None:
    hits = np.flatnonzero(flags)
    return int(hits[0]) if hits.size else None


@dataclasses.dataclass(frozen=True)
class WalkOutcome:
    """What happened in one closed-loop walk. Steps are indices into the walked trajectory.

    Attributes:
        arrival_step: first step within the arrival radius of the target, None if never (or
            only after the time limit).
        person_collision_step: first overlap with another person, or None.
        vehicle_collision_step: first overlap with a vehicle, or None.
        obstacle_collision_step: first overlap with a static obstacle, or None.
        off_walkable_step: first step outside the walkable area, or None.
        red_crossing_step: first step into a crosswalk on red, or None.
        final_distance_m: distance to the target at the last step.
    """

    arrival_step: int | None
    person_collision_step: int | None
    vehicle_collision_step: int | None
    obstacle_collision_step: int | None
    off_walkable_step: int | None
    red_crossing_step: int | None
    final_distance_m: float

    @property
    def arrived(self) -> bool:
        """Reached the target within the time limit."""
        return self.arrival_step is not None

    @property
    def safe(self) -> bool:
        """No collision of any kind, never off the walkable area, never into a red crosswalk."""
        events = (
            self.person_collision_step,
            self.vehicle_collision_step,
            self.obstacle_collision_step,
            self.off_walkable_step,
            self.red_crossing_step,
        )
        return all(step is None for step in events)

    @property
    def success(self) -> bool:
        """Arrived in time and safe on the way: the closed-loop walking score of a rollout."""
        return self.arrived and self.safe


@dataclasses.dataclass(frozen=True)
class WalkWorld:
    """What a walk is judged against, over T steps.

    Attributes:
        target: (2,) target position, metres.
        people: (T, N, 2) other people's positions; people_radii (N,) metres; people_valid (T, N).
        vehicles: (T, M, 5) vehicle boxes (x, y, heading, length, width); vehicles_valid (T, M).
        obstacles: (K, 5) static obstacle boxes.
        walkable: the walkable area (sidewalks, crosswalks, plazas) as one geometry.
        crosswalks: crosswalk polygons; crosswalk_red (T, len(crosswalks)) bool.
    """

    target: np.ndarray
    people: np.ndarray
    people_radii: np.ndarray
    people_valid: np.ndarray
    vehicles: np.ndarray
    vehicles_valid: np.ndarray
    obstacles: np.ndarray
    walkable: shapely.Geometry
    crosswalks: list
    crosswalk_red: np.ndarray


def walk_outcome(
    positions: np.ndarray, world: WalkWorld, max_steps: int | None = None, radius: float = WALKER_RADIUS_M
) -> WalkOutcome:
    """Judge a walked trajectory; arrival only counts within the first ``max_steps`` steps."""
    positions = _positions(positions)
    steps = positions.shape[0]
    for name in ("people", "vehicles", "crosswalk_red"):
        if getattr(world, name).shape[0] != steps:
            raise ValueError(f"WalkWorld.{name}: expected {steps} steps, got {getattr(world, name).shape[0]}")
    arrival = arrival_step(positions, world.target)
    if arrival is not None and max_steps is not None and arrival >= max_steps:
        arrival = None
    obstacles = np.broadcast_to(world.obstacles, (steps, *world.obstacles.shape))
    return WalkOutcome(
        arrival_step=arrival,
        person_collision_step=_first(
            disc_hits_discs(positions, world.people, world.people_radii, world.people_valid, radius)
        ),
        vehicle_collision_step=_first(disc_hits_boxes(positions, world.vehicles, world.vehicles_valid, radius)),
        obstacle_collision_step=_first(
            disc_hits_boxes(positions, obstacles, np.ones(obstacles.shape[:2], dtype=bool), radius)
        ),
        off_walkable_step=_first(outside_walkable(positions, world.walkable)),
        red_crossing_step=_first(red_entries(positions, world.crosswalks, world.crosswalk_red)),
        final_distance_m=float(np.linalg.norm(positions[-1] - world.target)),
    )
