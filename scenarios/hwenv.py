"""The bridge to highway-env: lanes, road networks and traffic drivers on our road maps.

Two directions:

- highway-env lanes -> :class:`~scenarios.roadmap.Lane` (sampling, shapes), used by the generator;
- :class:`~scenarios.roadmap.RoadMap` -> a highway-env ``RoadNetwork`` rebuilt from the stored
  analytic shapes, used by reactive traffic in the environment.

Traffic drivers are highway-env IDM/MOBIL vehicles extended with what highway-env lacks:
traffic lights at stop lines, right of way at unsignalised junctions and merges, and per-vehicle
parameters. highway-env's own collision handling is switched off (``collidable = False``):
collisions are judged by our metrics, never by the simulator.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import logging
from collections.abc import Callable

import numpy as np
import shapely
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from scenarios.lane_arrays import PRUNE_RADIUS
from scenarios.polyline_lane import PolylineLane
from scenarios.roadmap import Lane, LaneShape, RoadMap, StopLine
from scenarios.types import LightState

# On an imported map a driver's closest lane can switch to a lane overlapping its own (two lanes
# that merge); its route then no longer starts at the current lane, and highway-env warns every
# step while it takes the nearest next lane (as our array drivers do). The warning is noise.
logging.getLogger("highway_env.road.road").setLevel(logging.ERROR)

LaneIndex = tuple[str, str, int]
RoadUser = tuple[object, str, float, float, float]
"""(who, lane id, arc length along the lane in m, speed in m/s, length in m)."""


def lane_id_of(index: LaneIndex) -> str:
    """Our lane id for a highway-env lane index."""
    return f"{index[0]}>{index[1]}>{index[2]}"


def lane_index_of(lane_id: str) -> LaneIndex:
    """The highway-env lane index encoded in one of our lane ids."""
    start, end, idx = lane_id.split(">")
    return start, end, int(idx)


# ---- lane geometry ------------------------------------------------------------------------


def shape_of(lane: AbstractLane) -> LaneShape:
    """The exact :class:`LaneShape` of a highway-env lane."""
    if isinstance(lane, SineLane):
        return LaneShape(
            "sine",
            (
                *map(float, lane.start),
                *map(float, lane.end),
                float(lane.amplitude),
                float(lane.pulsation),
                float(lane.phase),
            ),
        )
    if isinstance(lane, StraightLane):
        return LaneShape("straight", (*map(float, lane.start), *map(float, lane.end)))
    if isinstance(lane, CircularLane):
        return LaneShape(
            "circular",
            (
                float(lane.center[0]),
                float(lane.center[1]),
                float(lane.radius),
                float(lane.start_phase),
                float(lane.end_phase),
                1.0 if lane.clockwise else 0.0,
            ),
        )
    return LaneShape("polyline", ())


def make_lane(shape: LaneShape, width: float, speed_limit: float, centerline: np.ndarray | None = None) -> AbstractLane:
    """Build a highway-env lane from a stored shape."""
    p = shape.params
    if shape.kind == "straight":
        return StraightLane(p[0:2], p[2:4], width=width, speed_limit=speed_limit)
    if shape.kind == "sine":
        return SineLane(p[0:2], p[2:4], p[4], p[5], p[6], width=width, speed_limit=speed_limit)
    if shape.kind == "circular":
        return CircularLane(p[0:2], p[2], p[3], p[4], clockwise=bool(p[5]), width=width, speed_limit=speed_limit)
    if centerline is None:
        raise ValueError("a polyline lane needs its centreline")
    return PolylineLane(centerline, width=width, speed_limit=speed_limit)


def sample_lane(
    lane: AbstractLane, tolerance: float = 0.005, decimals: int = 4
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample centreline, left and right boundaries of a lane, rounded to ``decimals``.

    Straight lanes need only their end points; curved ones are sampled so that chords stay
    within ``tolerance`` m of the arc (spacing ``sqrt(8 R tolerance)``, 0.5 to 10 m).

    Returns:
        Three (num_points, 2) float64 arrays.
    """
    if type(lane) is StraightLane:
        s = np.array([0.0, lane.length])
    else:
        radius = float(lane.radius) if isinstance(lane, CircularLane) else _min_radius(lane)
        spacing = float(np.clip(np.sqrt(8.0 * radius * tolerance), 0.5, 10.0))
        s = np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length / spacing)) + 1))
    half = lane.width / 2.0
    center = np.array([lane.position(si, 0.0) for si in s], dtype=np.float64)
    left = np.array([lane.position(si, half) for si in s], dtype=np.float64)
    right = np.array([lane.position(si, -half) for si in s], dtype=np.float64)
    return np.round(center, decimals), np.round(left, decimals), np.round(right, decimals)


def _min_radius(lane: AbstractLane) -> float:
    """Smallest radius of curvature of a lane, from headings sampled every 0.5 m."""
    s = np.arange(0.0, lane.length, 0.5)
    if len(s) < 3:
        return 1.0
    headings = np.unwrap([lane.heading_at(x) for x in s])
    curvature = np.abs(np.diff(headings)) / 0.5
    return float(1.0 / max(curvature.max(), 1e-6))


def network_from_roadmap(roadmap: RoadMap) -> RoadNetwork:
    """Rebuild the highway-env road network of a stored map, lane for lane."""
    network = FastNetwork()
    by_block: dict[tuple[str, str], dict[int, AbstractLane]] = collections.defaultdict(dict)
    for lane in roadmap.lanes:
        start, end, idx = lane_index_of(lane.id)
        by_block[(start, end)][idx] = make_lane(lane.shape, lane.width, lane.speed_limit, lane.centerline)
    for (start, end), lanes in by_block.items():
        if sorted(lanes) != list(range(len(lanes))):
            raise ValueError(f"roadblock {start}>{end} has lane indices {sorted(lanes)}, expected 0..{len(lanes) - 1}")
        for idx in range(len(lanes)):
            network.add_lane(start, end, lanes[idx])
    return network


# ---- a faster road --------------------------------------------------------------------


def local_coordinates_many(lane: AbstractLane, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised ``lane.local_coordinates`` for (N, 2) points, same formulas as highway-env."""
    if type(lane) is StraightLane or type(lane) is SineLane:
        delta = points - lane.start
        longitudinal = delta @ lane.direction
        lateral = delta @ lane.direction_lateral
        if type(lane) is SineLane:
            lateral = lateral - lane.amplitude * np.sin(lane.pulsation * longitudinal + lane.phase)
        return longitudinal, lateral
    if type(lane) is CircularLane:
        delta = points - lane.center
        phi = np.arctan2(delta[:, 1], delta[:, 0])
        phi = lane.start_phase + ((phi - lane.start_phase + np.pi) % (2 * np.pi) - np.pi)
        r = np.linalg.norm(delta, axis=1)
        return lane.direction * (phi - lane.start_phase) * lane.radius, lane.direction * (lane.radius - r)
    if type(lane) is PolylineLane:
        return lane.local_coordinates_many(points)
    coords = np.array([lane.local_coordinates(p) for p in points], dtype=np.float64).reshape(-1, 2)
    return coords[:, 0], coords[:, 1]


class FastNetwork(RoadNetwork):
    """highway-env's ``RoadNetwork`` with a vectorised closest-lane lookup (same answers).

    Every vehicle step asks for its closest lane; the stock lookup loops over all lanes.
    """

    def add_lane(self, _from: str, _to: str, lane: AbstractLane) -> None:
        """Add a lane and drop the lookup tables."""
        super().add_lane(_from, _to, lane)
        self._tables = None

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None) -> LaneIndex:
        """Index of the lane minimising highway-env's ``distance_with_heading``."""
        tables = getattr(self, "_tables", None) or self._build_tables()
        indexes, lanes, groups = tables
        point = np.asarray(position, dtype=np.float64)
        costs = self._costs(groups, lanes, point, heading, prune=True)
        if costs.min() > PRUNE_RADIUS:  # pruning is exact only when the best lies within the radius
            costs = self._costs(groups, lanes, point, heading, prune=False)
        return indexes[int(np.argmin(costs))]

    def _costs(self, groups, lanes, point: np.ndarray, heading: float | None, prune: bool) -> np.ndarray:
        """highway-env's ``distance_with_heading`` to every lane (inf for pruned polyline lanes)."""
        costs = np.full(len(lanes), np.inf)
        for kind, members in groups.items():
            if prune and kind == "PolylineLane":
                members = _near_polylines(lanes, members, point)
                if not members:
                    continue
            longs, lats, heads = _coords_and_headings(kind, [lanes[m] for m in members], point)
            lengths = np.array([lanes[m].length for m in members])
            cost = np.abs(lats) + np.maximum(longs - lengths, 0) + np.maximum(-longs, 0)
            if heading is not None:
                cost = cost + np.abs(((heading - heads) + np.pi) % (2 * np.pi) - np.pi)
            costs[members] = cost
        return costs

    def _build_tables(self):
        indexes, lanes = [], []
        for _from, to_dict in self.graph.items():
            for _to, group in to_dict.items():
                for _id, lane in enumerate(group):
                    indexes.append((_from, _to, _id))
                    lanes.append(lane)
        self._tables = (indexes, lanes, _group_by_kind(lanes))
        return self._tables


def _near_polylines(lanes: list, members: list[int], point: np.ndarray) -> list[int]:
    """The polyline lanes of ``members`` whose box lies within ``PRUNE_RADIUS`` of ``point``."""
    lo, hi = _boxes(tuple(lanes[m] for m in members))
    gap = np.maximum(np.maximum(lo - point, point - hi), 0.0)
    near = np.hypot(gap[:, 0], gap[:, 1]) <= PRUNE_RADIUS
    return [m for m, keep in zip(members, near, strict=True) if keep]


@functools.lru_cache(maxsize=64)
def _boxes(lanes: tuple[PolylineLane, ...]) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.array([lane.centerline.min(axis=0) for lane in lanes]),
        np.array([lane.centerline.max(axis=0) for lane in lanes]),
    )


def _group_by_kind(lanes: list[AbstractLane]) -> dict[str, list[int]]:
    groups: dict[str, list[int]] = collections.defaultdict(list)
    for i, lane in enumerate(lanes):
        known = (StraightLane, SineLane, CircularLane, PolylineLane)
        groups[type(lane).__name__ if type(lane) in known else f"other{i}"].append(i)
    return groups


def _coords_and_headings(kind: str, lanes: list[AbstractLane], point: np.ndarray):
    """(longitudinal, lateral, lane heading there) of one point on several lanes of one kind."""
    if kind in ("StraightLane", "SineLane"):
        start = np.array([lane.start for lane in lanes])
        direction = np.array([lane.direction for lane in lanes])
        lateral_dir = np.array([lane.direction_lateral for lane in lanes])
        delta = point - start
        longs = np.sum(delta * direction, axis=1)
        lats = np.sum(delta * lateral_dir, axis=1)
        heads = np.array([lane.heading for lane in lanes])
        if kind == "SineLane":
            amp = np.array([lane.amplitude for lane in lanes])
            puls = np.array([lane.pulsation for lane in lanes])
            phase = np.array([lane.phase for lane in lanes])
            lats = lats - amp * np.sin(puls * longs + phase)
            heads = heads + np.arctan(amp * puls * np.cos(puls * longs + phase))
        return longs, lats, heads
    if kind == "CircularLane":
        center = np.array([lane.center for lane in lanes])
        radius = np.array([lane.radius for lane in lanes])
        start = np.array([lane.start_phase for lane in lanes])
        direction = np.array([lane.direction for lane in lanes])
        delta = point - center
        phi = np.arctan2(delta[:, 1], delta[:, 0])
        phi = start + ((phi - start + np.pi) % (2 * np.pi) - np.pi)
        r = np.linalg.norm(delta, axis=1)
        longs = direction * (phi - start) * radius
        lats = direction * (radius - r)
        heads = (direction * longs / radius + start) + np.pi / 2 * direction
        return longs, lats, heads
    if kind == "PolylineLane":  # few lanes once pruned: each lane's own (bit-identical) answers
        coords = np.array([lane.local_coordinates(point) for lane in lanes], dtype=np.float64).reshape(-1, 2)
        heads = np.array([lane.heading_at(s) for lane, s in zip(lanes, coords[:, 0], strict=True)])
        return coords[:, 0], coords[:, 1], heads
    lane = lanes[0]
    s, r = lane.local_coordinates(point)
    return np.array([s]), np.array([r]), np.array([lane.heading_at(s)])


class FastRoad(Road):
    """highway-env's ``Road`` with a vectorised neighbour search giving the same answers.

    The stock search calls ``local_coordinates`` once per object per searched lane in Python;
    here each searched lane projects every object at once.
    """

    def act(self) -> None:
        """Every vehicle decides; positions do not move meanwhile, so they are gathered once."""
        everyone = [v for v in self.vehicles + self.objects if not isinstance(v, Landmark)]
        self._act_cache = (everyone, np.array([v.position for v in everyone], dtype=np.float64).reshape(-1, 2))
        try:
            super().act()
        finally:
            self._act_cache = None

    def _candidates(self, vehicle) -> tuple[list, np.ndarray]:
        cache = getattr(self, "_act_cache", None)
        if cache is None:
            everyone = [v for v in self.vehicles + self.objects if not isinstance(v, Landmark)]
            cache = (everyone, np.array([v.position for v in everyone], dtype=np.float64).reshape(-1, 2))
        everyone, points = cache
        keep = np.array([v is not vehicle for v in everyone], dtype=bool)
        return [v for v, k in zip(everyone, keep, strict=True) if k], points[keep]

    def neighbour_vehicles(self, vehicle, lane_index: LaneIndex = None):
        """Preceding and following objects of ``vehicle`` on ``lane_index`` (see ``Road``)."""
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        others, points = self._candidates(vehicle)
        if not others:
            return None, None
        matched = np.zeros(len(others), dtype=bool)
        s_values = np.zeros(len(others))
        for search_lane, offset in self._search_lanes(lane, lane_index):
            s_v, lat = local_coordinates_many(search_lane, points)
            width = search_lane.width_at(0.0) if hasattr(search_lane, "width") else None
            half = (
                (width / 2 + 1.0) if width is not None else np.array([search_lane.width_at(x) / 2 + 1.0 for x in s_v])
            )
            on = (
                (np.abs(lat) <= half)
                & (s_v >= -search_lane.VEHICLE_LENGTH)
                & (s_v < search_lane.length + search_lane.VEHICLE_LENGTH)
            )
            new = on & ~matched
            s_values[new] = s_v[new] + offset
            matched |= new
        front = np.flatnonzero(matched & (s_values >= s))
        rear = np.flatnonzero(matched & (s_values < s))
        v_front = others[front[np.flatnonzero(s_values[front] == s_values[front].min())[-1]]] if front.size else None
        v_rear = others[rear[np.flatnonzero(s_values[rear] == s_values[rear].max())[0]]] if rear.size else None
        return v_front, v_rear

    def _search_lanes(self, lane: AbstractLane, lane_index: LaneIndex) -> list[tuple[AbstractLane, float]]:
        lanes_offsets: list[tuple[AbstractLane, float]] = [(lane, 0.0)]
        if not self.neighbour_vehicles_connected_lanes:
            return lanes_offsets
        _from, _to, _id = lane_index
        for next_lanes in self.network.graph.get(_to, {}).values():
            if _id < len(next_lanes):
                lanes_offsets.append((next_lanes[_id], lane.length))
            elif next_lanes:
                lanes_offsets.append((next_lanes[0], lane.length))
        for to_dict in self.network.graph.values():
            if _from in to_dict:
                prev_lanes = to_dict[_from]
                if _id < len(prev_lanes):
                    prev_lane = prev_lanes[_id]
                elif prev_lanes:
                    prev_lane = prev_lanes[0]
                else:
                    continue
                lanes_offsets.append((prev_lane, -prev_lane.length))
        return lanes_offsets


# ---- right of way -------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Conflict:
    """Where a yielding lane meets a lane with right of way.

    Attributes:
        priority_lane: Lane with right of way.
        s_self: Arc length of the conflict point along the yielding lane in m.
        upstream: (lane id, distance from that lane's start to the conflict point) for the
            priority lane and its predecessors within the search radius.
    """

    priority_lane: str
    s_self: float
    upstream: tuple[tuple[str, float], ...]


def conflict_point(yielding: Lane, priority: Lane) -> tuple[float, float]:
    """Arc lengths (along ``yielding``, along ``priority``) of where two lanes meet.

    Crossing centrelines meet at their intersection; a lane feeding the priority lane meets
    it at its start; two lanes joining the same successor meet at their ends.
    """
    a, b = shapely.LineString(yielding.centerline), shapely.LineString(priority.centerline)
    if yielding.successors and set(yielding.successors) & {priority.id}:
        return yielding.length, 0.0
    if set(yielding.successors) & set(priority.successors):
        return yielding.length, priority.length
    crossing = a.intersection(b)
    if not crossing.is_empty:
        point = crossing if crossing.geom_type == "Point" else shapely.get_geometry(crossing, 0)
        if point.geom_type != "Point":
            point = shapely.Point(shapely.get_coordinates(point)[0])
        return float(a.project(point)), float(b.project(point))
    nearest = shapely.ops.nearest_points(shapely.Point(yielding.centerline[-1]), b)[1]
    return yielding.length, float(b.project(nearest))


def build_conflicts(roadmap: RoadMap, radius: float = 90.0) -> dict[str, tuple[Conflict, ...]]:
    """Conflicts of every yielding lane, with the upstream lanes to watch on each priority lane."""
    conflicts: dict[str, tuple[Conflict, ...]] = {}
    for lane in roadmap.lanes:
        items = []
        for pid in lane.yields_to:
            priority = roadmap.lane(pid)
            s_self, s_prio = conflict_point(lane, priority)
            items.append(Conflict(pid, s_self, _upstream(roadmap, priority, s_prio, radius, exclude=lane.id)))
        if items:
            conflicts[lane.id] = tuple(items)
    return conflicts


def _upstream(
    roadmap: RoadMap, lane: Lane, s_conflict: float, radius: float, exclude: str
) -> tuple[tuple[str, float], ...]:
    """Lanes from which a vehicle reaches ``s_conflict`` on ``lane`` within ``radius`` m."""
    found = {lane.id: s_conflict}
    frontier = [(lane.id, s_conflict)]
    while frontier:
        lane_id, offset = frontier.pop()
        for pred_id in roadmap.lane(lane_id).predecessors:
            pred = roadmap.lane(pred_id)
            if pred_id == exclude or lane_id in pred.yields_to or pred_id in found:
                continue
            total = offset + pred.length
            if offset < radius:
                found[pred_id] = total
                frontier.append((pred_id, total))
    return tuple(sorted(found.items()))


# ---- traffic control ----------------------------------------------------------------------


class TrafficControl:
    """Lights and right of way, shared by every driver of one scene.

    Args:
        roadmap: The scene's map.
        light_state: Function from a light group to its current state.
    """

    COMMIT_DISTANCE = 1.0  # m before a lane's end after which a driver no longer stops for it

    def __init__(self, roadmap: RoadMap, light_state: Callable[[int], LightState]) -> None:
        self.roadmap = roadmap
        self.light_state = light_state
        self.stop_lines: dict[str, StopLine] = {line.lane_id: line for line in roadmap.stop_lines}
        self.conflicts = build_conflicts(roadmap)

    def must_stop_at(self, line: StopLine, decision: dict, gap: float, speed: float, max_decel: float) -> bool:
        """Whether a driver ``gap`` m before ``line`` must stop, latching yellow decisions.

        On yellow a driver stops if it can do so at ``max_decel`` or less, and keeps that
        decision until green; on red it stops unless it is already past the line.
        """
        state = self.light_state(line.light_group)
        if state == LightState.GREEN:
            decision.pop(line.id, None)
            return False
        if state == LightState.YELLOW:
            if line.id not in decision:
                decision[line.id] = gap > speed * speed / (2.0 * max_decel)
            return decision[line.id]
        if state == LightState.RED:
            return gap > -0.5 or decision.get(line.id, True)
        return False

    def blocked(
        self,
        lane_id: str,
        distance: float,
        speed: float,
        users: list[RoadUser],
        me: object,
        accel: float = 1.5,
        margin: float = 2.0,
    ) -> bool:
        """Whether entering ``lane_id`` now would cut off traffic that has right of way.

        The driver, ``distance`` m before the lane at ``speed``, needs the time to reach and
        clear each conflict point accelerating at ``accel``; every priority user must arrive
        at least ``margin`` s later, and none may be in the conflict zone.

        Args:
            lane_id: The lane about to be entered.
            distance: Driver's front bumper to the lane's start in m.
            speed: Driver's speed in m/s.
            users: Every road user of the scene this tick.
            me: The asking driver (skipped among ``users``).
            accel: Acceleration the driver will use in m/s^2.
            margin: Required time gap in s.
        """
        for conflict in self.conflicts.get(lane_id, ()):
            upstream = dict(conflict.upstream)
            need = time_to_cover(distance + conflict.s_self + 6.0, speed, accel)
            seen = [
                (upstream[lane] - s, length, v)
                for who, lane, s, v, length in users
                if who is not me and lane in upstream
            ]
            if seen and cuts_off(need, *np.array(seen).T, margin).any():
                return True
        return False


def cuts_off(
    need: np.ndarray, gap: np.ndarray, length: np.ndarray, speed: np.ndarray, margin: float = 2.0
) -> np.ndarray:
    """Whether priority users ``gap`` m before a conflict point forbid entering it (elementwise).

    A user within half its length + 2 m of the point blocks it; one within 100 m blocks it if it
    arrives less than ``need + margin`` s from now (``need``: the yielding driver's time to
    reach and clear the point).
    """
    half = length / 2.0 + 2.0
    considered = (gap >= -half) & (gap <= 100.0)
    return considered & ((gap <= half) | ((gap - length / 2.0) / np.maximum(speed, 0.5) < need + margin))


def time_to_cover(distance, speed, accel: float, top_speed: float = 10.0):
    """Seconds to travel ``distance`` m from ``speed`` accelerating at ``accel`` up to ``top_speed`` (elementwise)."""
    speed = np.maximum(speed, 0.0)
    t_acc = (top_speed - speed) / accel
    d_acc = speed * t_acc + 0.5 * accel * t_acc**2
    with np.errstate(invalid="ignore"):  # the root of a branch not taken may be imaginary
        reach = (-speed + np.sqrt(speed**2 + 2.0 * accel * distance)) / accel
    accelerating = np.where(d_acc >= distance, reach, t_acc + (distance - d_acc) / top_speed)
    return np.where(speed >= top_speed, distance / np.maximum(speed, 0.1), accelerating)


def idm_free_accel(speed, target, comfort_acc: float, delta: float = 4.0):
    """IDM free-road term (elementwise)."""
    return comfort_acc * (1.0 - (np.maximum(speed, 0.0) / np.maximum(target, 0.1)) ** delta)


def idm_gap_accel(speed, target, gap, closing, params: IdmParameters):
    """IDM acceleration behind a leader ``gap`` m ahead closing at ``closing`` m/s (elementwise)."""
    desired = params.min_gap + np.maximum(
        0.0, speed * params.time_headway + speed * closing / (2.0 * np.sqrt(params.comfort_acc * params.comfort_decel))
    )
    return (
        idm_free_accel(speed, target, params.comfort_acc, params.delta)
        - params.comfort_acc * (desired / np.maximum(gap, 0.1)) ** 2
    )


@dataclasses.dataclass(frozen=True)
class IdmParameters:
    """One driver's IDM/MOBIL parameters.

    Attributes:
        target_speed: Desired speed in m/s (capped by lane speed limits).
        time_headway: Desired time gap in s.
        min_gap: Jam distance in m.
        comfort_acc: Maximum comfortable acceleration in m/s^2.
        comfort_decel: Comfortable deceleration (positive) in m/s^2.
        delta: Velocity exponent.
        politeness: MOBIL politeness.
    """

    target_speed: float = 12.0
    time_headway: float = 1.5
    min_gap: float = 2.5
    comfort_acc: float = 1.5
    comfort_decel: float = 3.0
    delta: float = 4.0
    politeness: float = 0.2


class TrafficVehicle(IDMVehicle):
    """An IDM/MOBIL driver that stops at red lights, yields, and can follow a script.

    highway-env reads IDM constants as attributes, so per-vehicle values are set on the
    instance. ``script`` maps a scene time to an override: ``("accel", value)`` replaces the
    longitudinal command, ``("lane", index)`` forces a lane change.
    """

    def __init__(
        self,
        road: Road,
        position,
        heading: float,
        speed: float,
        params: IdmParameters,
        control: TrafficControl,
        length: float = 4.6,
        width: float = 1.9,
        **kwargs,
    ) -> None:
        super().__init__(road, position, heading, speed, target_speed=params.target_speed, **kwargs)
        self.LENGTH, self.WIDTH = length, width
        self.diagonal = float(np.hypot(length, width))
        self.TIME_WANTED = params.time_headway
        self.DISTANCE_WANTED = params.min_gap + length
        self.COMFORT_ACC_MAX = params.comfort_acc
        self.COMFORT_ACC_MIN = -params.comfort_decel
        self.DELTA = params.delta
        self.POLITENESS = params.politeness
        self.params = params
        self.control = control
        self.collidable = False
        self.check_collisions = False
        self.decisions: dict = {}
        self.script: list[tuple[float, float, str, float]] = []  # (t_start, t_end, kind, value)
        self.clock: Callable[[], float] = lambda: 0.0
        self.users: Callable[[], list[RoadUser]] = list

    def change_lane_policy(self) -> None:
        """MOBIL, but never into a forbidden lane (e.g. an acceleration lane)."""
        if self.lane_index == self.target_lane_index:
            candidates = [
                li
                for li in self.road.network.side_lanes(self.lane_index)
                if not self.road.network.get_lane(li).forbidden
            ]
            if not candidates:
                return
        super().change_lane_policy()
        if self.road.network.get_lane(self.target_lane_index).forbidden and self.target_lane_index != self.lane_index:
            self.target_lane_index = self.lane_index

    def act(self, action=None) -> None:
        """IDM/MOBIL, then the tighter of stop-line, right-of-way and scripted constraints."""
        now = self.clock()
        forced = self._scripted(now, "lane")
        if forced is not None and int(forced) < len(self.road.network.graph[self.lane_index[0]][self.lane_index[1]]):
            self.target_lane_index = (self.lane_index[0], self.lane_index[1], int(forced))
            self.enable_lane_change = False
        super().act()
        accel = min(self.action["acceleration"], self._control_accel())
        scripted = self._scripted(now, "accel")
        if scripted is not None:
            accel = scripted
        self.action["acceleration"] = float(np.clip(accel, -9.0, self.ACC_MAX))

    def _scripted(self, now: float, kind: str) -> float | None:
        for start, end, what, value in self.script:
            if what == kind and start <= now < end:
                return value
        return None

    def _control_accel(self) -> float:
        lane_id = lane_id_of(self.lane_index)
        lane = self.lane
        s = lane.local_coordinates(self.position)[0]
        front = s + self.LENGTH / 2.0
        accel = np.inf
        line = self.control.stop_lines.get(lane_id)
        if line is not None and front < line.s + 0.5:
            gap = line.s - 1.0 - front
            if self.control.must_stop_at(line, self.decisions, gap, self.speed, 3.0):
                accel = min(accel, idm_gap_accel(self.speed, self.target_speed, gap, self.speed, self.params))
        next_id = self._next_lane_id()
        if next_id is not None and next_id in self.control.conflicts:
            to_end = lane.length - front
            if to_end > TrafficControl.COMMIT_DISTANCE and self.control.blocked(
                next_id, to_end, self.speed, self.users(), self, accel=self.params.comfort_acc
            ):
                accel = min(accel, idm_gap_accel(self.speed, self.target_speed, to_end - 1.0, self.speed, self.params))
        return accel

    def _next_lane_id(self) -> str | None:
        if self.route and len(self.route) > 1 and self.route[0][:2] == self.lane_index[:2]:
            nxt = self.route[1]
            idx = nxt[2] if nxt[2] is not None else 0
            return lane_id_of((nxt[0], nxt[1], idx))
        return None


class ProxyVehicle(Vehicle):
    """A vehicle whose state is set from outside every tick (the ego, or a replayed track).

    Other drivers see it through highway-env's neighbour search; it never moves by itself.
    """

    def __init__(self, road: Road, position, heading: float, speed: float, length: float, width: float) -> None:
        super().__init__(road, position, heading, speed)
        self.LENGTH, self.WIDTH = length, width
        self.diagonal = float(np.hypot(length, width))
        self.collidable = False
        self.check_collisions = False

    def act(self, action=None) -> None:
        """Proxies take no decisions."""

    def step(self, dt: float) -> None:
        """Proxies are moved by :meth:`set_state`."""

    def set_state(self, position: np.ndarray, heading: float, speed: float) -> None:
        """Place the proxy and refresh its lane."""
        self.position = np.asarray(position, dtype=np.float64).copy()
        self.heading = float(heading)
        self.speed = float(speed)
        self.on_state_update()
