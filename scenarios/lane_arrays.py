"""A road network's lanes as arrays: highway-env's lane geometry, vectorised over lanes and points.

Straight, sine and circular lanes (the shapes our maps store) are evaluated with highway-env's
own formulas (``StraightLane``, ``SineLane``, ``CircularLane``), and polyline lanes (imported road
networks) with the formulas of :mod:`scenarios.polyline_lane`, so vectorised answers equal the
per-lane ones to rounding. Lanes are numbered in the network graph's order, the order
highway-env's (and our ``FastNetwork``'s) closest-lane search takes them in.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane

from scenarios import polyline_lane
from scenarios.polyline_lane import PolylineLane, PolylineTables

STRAIGHT, SINE, CIRCULAR, POLYLINE = 0, 1, 2, 3
VEHICLE_LENGTH = AbstractLane.VEHICLE_LENGTH  # highway-env's lane margin, 5 m
PRUNE_RADIUS = 15.0  # m: polyline lanes farther than this are left out of a closest-lane search


def wrap_to_pi(x: np.ndarray) -> np.ndarray:
    """highway-env's ``wrap_to_pi`` (to [-pi, pi))."""
    return ((x + np.pi) % (2 * np.pi)) - np.pi


@dataclasses.dataclass(frozen=True, eq=False)
class LaneArrays:
    """Every lane of a network, in graph order.

    Attributes:
        index: (from, to, id) of each lane.
        kind: (L,) STRAIGHT, SINE, CIRCULAR or POLYLINE.
        start, direction, lateral: (L, 2) straight and sine lanes' frame.
        heading: (L,) straight and sine lanes' heading.
        amplitude, pulsation, phase: (L,) sine lanes' wave.
        center: (L, 2); radius, start_phase, sign: (L,) circular lanes (sign = +1 clockwise).
        length, width, speed_limit: (L,).
        search: (L, S) lanes a neighbour search on each lane looks at, in highway-env's order
            (the lane, its next lanes, its previous lanes), -1 padded; offset: (L, S) their
            arc-length offset.
        dead_end: (L,) whether no lane leaves the lane's end node.
        poly: Polyline lanes' segment tables, (L, P, ...) padded (a 2-vertex dummy on other lanes).
    """

    index: tuple[tuple[str, str, int], ...]
    kind: np.ndarray
    start: np.ndarray
    direction: np.ndarray
    lateral: np.ndarray
    heading: np.ndarray
    amplitude: np.ndarray
    pulsation: np.ndarray
    phase: np.ndarray
    center: np.ndarray
    radius: np.ndarray
    start_phase: np.ndarray
    sign: np.ndarray
    length: np.ndarray
    width: np.ndarray
    speed_limit: np.ndarray
    search: np.ndarray
    offset: np.ndarray
    dead_end: np.ndarray
    poly: PolylineTables

    @property
    def row_of(self) -> dict[tuple[str, str, int], int]:
        """(from, to, id) -> row."""
        return {index: i for i, index in enumerate(self.index)}

    @functools.cached_property
    def _tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(L, 7) frame (start, direction, lateral, heading), (L, 3) wave and (L, 5) circle tables.

        Three tables, so that a query gathers only what its lanes' shapes need.
        """
        frame = np.column_stack([self.start, self.direction, self.lateral, self.heading])
        wave = np.column_stack([self.amplitude, self.pulsation, self.phase])
        circle = np.column_stack([self.center, self.radius, self.start_phase, self.sign])
        return frame, wave, circle

    @functools.cached_property
    def _kinds(self) -> frozenset[int]:
        """The lane shapes present in the table."""
        return frozenset(int(k) for k in np.unique(self.kind))

    def _gather(self, lanes: np.ndarray) -> tuple:
        """(frame, wave, circle, kind, poly) of ``lanes``; wave, circle, poly None where no lane has that shape."""
        frame, wave, circle = self._tables
        kind = self.kind[lanes]
        has_sine = SINE in self._kinds and (kind == SINE).any()
        has_circle = CIRCULAR in self._kinds and (kind == CIRCULAR).any()
        poly = None
        if POLYLINE in self._kinds and (kind == POLYLINE).any():
            p = self.poly
            poly = PolylineTables(*(getattr(p, f.name)[lanes] for f in dataclasses.fields(PolylineTables)))
        return frame[lanes], wave[lanes] if has_sine else None, circle[lanes] if has_circle else None, kind, poly

    def local(self, lanes: np.ndarray, points: np.ndarray, per_lane: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(longitudinal, lateral) of ``points`` (..., 2) on ``lanes`` (...) (``local_coordinates``).

        Args:
            lanes: Lane rows.
            points: Positions in m, broadcast against ``lanes``.
            per_lane: Round as a lane's own ``local_coordinates`` does (``np.dot`` of 2-vectors,
                which fuses the second product into the sum); False rounds as the vectorised
                closest-lane search (``FastNetwork``) does. Drivers near a standstill amplify a
                last-bit difference, so the two must not be mixed up.
        """
        return self._local(self._gather(lanes), points, per_lane)

    def _local(self, g, points: np.ndarray, per_lane: bool) -> tuple[np.ndarray, np.ndarray]:
        frame, wave, circle, kind, poly = g
        dot = np.vecdot if per_lane else _plain_dot
        delta = points - frame[..., 0:2]
        longitudinal = dot(delta, frame[..., 2:4])
        lateral = dot(delta, frame[..., 4:6])
        if wave is not None:
            shift = wave[..., 0] * np.sin(wave[..., 1] * longitudinal + wave[..., 2])
            lateral = np.where(kind == SINE, lateral - shift, lateral)
        if circle is not None:
            around = points - circle[..., 0:2]
            phi = np.arctan2(around[..., 1], around[..., 0])
            start = circle[..., 3]
            phi = start + wrap_to_pi(phi - start)
            r = np.sqrt(dot(around, around))
            radius, sign, circular = circle[..., 2], circle[..., 4], kind == CIRCULAR
            longitudinal = np.where(circular, sign * (phi - start) * radius, longitudinal)
            lateral = np.where(circular, sign * (radius - r), lateral)
        if poly is not None:
            s_poly, r_poly = polyline_lane.project(poly, points)
            longitudinal = np.where(kind == POLYLINE, s_poly, longitudinal)
            lateral = np.where(kind == POLYLINE, r_poly, lateral)
        return longitudinal, lateral

    def heading_at(self, lanes: np.ndarray, longitudinal: np.ndarray) -> np.ndarray:
        """Lane heading at arc length ``longitudinal`` (``heading_at``)."""
        return self._heading_at(self._gather(lanes), longitudinal)

    def _heading_at(self, g, longitudinal: np.ndarray) -> np.ndarray:
        frame, wave, circle, kind, poly = g
        out = frame[..., 6]
        if wave is not None:
            slope = np.arctan(wave[..., 0] * wave[..., 1] * np.cos(wave[..., 1] * longitudinal + wave[..., 2]))
            out = out + np.where(kind == SINE, slope, 0.0)
        if circle is not None:
            circular = kind == CIRCULAR
            sign, radius = circle[..., 4], np.where(circular, circle[..., 2], 1.0)
            out = np.where(circular, sign * longitudinal / radius + circle[..., 3] + np.pi / 2 * sign, out)
        if poly is not None:
            s = np.broadcast_to(longitudinal, np.broadcast_shapes(np.shape(longitudinal), kind.shape))
            out = np.where(kind == POLYLINE, polyline_lane.heading_at(poly, s), out)
        return out

    def closest(self, points: np.ndarray, headings: np.ndarray | None, candidates: np.ndarray) -> np.ndarray:
        """Row of the lane minimising highway-env's ``distance_with_heading`` for each point.

        Polyline lanes farther than ``PRUNE_RADIUS`` from a point (by bounding box) are left out
        of its search; that is exact, since such a lane's cost is at least that distance (see
        :func:`scenarios.polyline_lane._finish`), and a point whose best cost exceeds the radius
        is searched again over every candidate.

        Args:
            points: (N, 2) positions in m.
            headings: (N,) headings in rad (None: position only, as ``distance``).
            candidates: (N, K) rows each point may take (its map's lanes in graph order), -1 padded,
                or (1, K) rows every point may take; the first of equal costs wins, as in highway-env.
        """
        if POLYLINE not in self._kinds:
            return self._closest(points, headings, candidates)[0]
        full = np.broadcast_to(candidates, (len(points), candidates.shape[1]))
        rows, cost = self._closest(points, headings, self._near(points, full))
        far = cost > PRUNE_RADIUS
        if far.any():
            rows[far] = self._closest(points[far], None if headings is None else headings[far], full[far])[0]
        return rows

    def _closest(self, points, headings, candidates) -> tuple[np.ndarray, np.ndarray]:
        lanes = np.maximum(candidates, 0)
        g = self._gather(lanes)
        s, r = self._local(g, points[:, None, :], per_lane=False)
        cost = np.abs(r) + np.maximum(s - self.length[lanes], 0) + np.maximum(0 - s, 0)
        if headings is not None:
            cost = cost + np.abs(wrap_to_pi(headings[:, None] - self._heading_at(g, s)))
        cost = np.where(candidates >= 0, cost, np.inf)
        best = np.argmin(cost, axis=1)
        at = np.arange(len(points))
        return candidates[at if len(candidates) > 1 else 0, best].copy(), cost[at, best]

    def _near(self, points: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Each point's candidates within ``PRUNE_RADIUS`` (bounding box), first, in their order."""
        lo, hi = self._boxes
        lanes = np.maximum(candidates, 0)
        gap = np.maximum(np.maximum(lo[lanes] - points[:, None, :], points[:, None, :] - hi[lanes]), 0.0)
        keep = (np.hypot(gap[..., 0], gap[..., 1]) <= PRUNE_RADIUS) & (candidates >= 0)
        width = max(int(keep.sum(axis=1).max()), 1)
        order = np.argsort(~keep, axis=1, kind="stable")[:, :width]
        return np.where(np.take_along_axis(keep, order, axis=1), np.take_along_axis(candidates, order, axis=1), -1)

    @functools.cached_property
    def _boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """(L, 2) lower and upper corners of each polyline lane's box (infinite for other shapes)."""
        polyline = (self.kind == POLYLINE)[:, None]
        lo = np.where(polyline, self.poly.vertices.min(axis=1), -np.inf)
        hi = np.where(polyline, self.poly.vertices.max(axis=1), np.inf)
        return lo, hi

    @classmethod
    def concat(cls, parts: list[LaneArrays]) -> LaneArrays:
        """Several networks' lanes in one table (each part's rows after the previous parts')."""
        offsets = np.cumsum([0] + [len(p.index) for p in parts[:-1]])
        width = max(p.search.shape[1] for p in parts)
        search = [np.pad(p.search, ((0, 0), (0, width - p.search.shape[1])), constant_values=-1) for p in parts]
        search = [np.where(rows >= 0, rows + o, -1) for rows, o in zip(search, offsets, strict=True)]
        offset = [np.pad(p.offset, ((0, 0), (0, width - p.offset.shape[1]))) for p in parts]
        fields = {
            f.name: np.concatenate([getattr(p, f.name) for p in parts])
            for f in dataclasses.fields(cls)
            if f.name not in ("index", "search", "offset", "poly")
        }
        index = tuple(i for p in parts for i in p.index)
        poly = _concat_poly([p.poly for p in parts])
        return cls(index=index, search=np.concatenate(search), offset=np.concatenate(offset), poly=poly, **fields)


def _concat_poly(parts: list[PolylineTables]) -> PolylineTables:
    """Several padded polyline tables in one, padded to the widest."""
    width = max(p.vertices.shape[1] for p in parts)
    rows = [
        PolylineTables(*(getattr(p, f.name)[i] for f in dataclasses.fields(PolylineTables)))
        for p in parts
        for i in range(p.vertices.shape[0])
    ]
    return polyline_lane.pad_tables(rows, width)


_DUMMY = polyline_lane.polyline_tables(np.array([[0.0, 0.0], [1.0, 0.0]]))


def _poly_tables(lanes: list[AbstractLane]) -> PolylineTables:
    return polyline_lane.pad_tables([lane.tables if type(lane) is PolylineLane else _DUMMY for lane in lanes])


def _plain_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a0 b0 + a1 b1`` with both products rounded (as numpy's ``sum`` of the products)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _kind(lane: AbstractLane) -> int:
    if type(lane) is SineLane:
        return SINE
    if type(lane) is StraightLane:
        return STRAIGHT
    if type(lane) is CircularLane:
        return CIRCULAR
    if type(lane) is PolylineLane:
        return POLYLINE
    raise ValueError(f"lane arrays take straight, sine, circular and polyline lanes; found a {type(lane).__name__}")


def lane_arrays(network) -> LaneArrays:
    """The lanes of a highway-env ``RoadNetwork`` as arrays (see :class:`LaneArrays`)."""
    index, lanes = [], []
    for _from, to_dict in network.graph.items():
        for _to, group in to_dict.items():
            for _id, lane in enumerate(group):
                index.append((_from, _to, _id))
                lanes.append(lane)
    n = len(lanes)
    fields = {name: np.zeros(n) for name in ("heading", "amplitude", "pulsation", "phase", "radius", "start_phase")}
    fields |= {name: np.zeros((n, 2)) for name in ("start", "direction", "lateral", "center")}
    fields["sign"] = np.ones(n)
    for i, lane in enumerate(lanes):
        if type(lane) in (StraightLane, SineLane):
            fields["start"][i], fields["direction"][i] = lane.start, lane.direction
            fields["lateral"][i], fields["heading"][i] = lane.direction_lateral, lane.heading
        if type(lane) is SineLane:
            fields["amplitude"][i], fields["pulsation"][i], fields["phase"][i] = (
                lane.amplitude,
                lane.pulsation,
                lane.phase,
            )
        if type(lane) is CircularLane:
            fields["center"][i], fields["radius"][i] = lane.center, lane.radius
            fields["start_phase"][i], fields["sign"][i] = lane.start_phase, lane.direction
    search, offset = _search_lanes(network, index, lanes)
    return LaneArrays(
        index=tuple(index),
        kind=np.array([_kind(lane) for lane in lanes], dtype=np.int64),
        length=np.array([lane.length for lane in lanes], dtype=np.float64),
        width=np.array([lane.width for lane in lanes], dtype=np.float64),
        speed_limit=np.array([lane.speed_limit for lane in lanes], dtype=np.float64),
        search=search,
        offset=offset,
        dead_end=np.array([not network.graph.get(to) for _, to, _ in index], dtype=bool),
        poly=_poly_tables(lanes),
        **fields,
    )


def _search_lanes(network, index: list, lanes: list) -> tuple[np.ndarray, np.ndarray]:
    """For each lane, the lanes ``FastRoad.neighbour_vehicles`` searches and their offsets, in its order."""
    row = {key: i for i, key in enumerate(index)}
    found = []
    for (_from, _to, _id), lane in zip(index, lanes, strict=True):
        slots = [(row[(_from, _to, _id)], 0.0)]
        for next_to, next_lanes in network.graph.get(_to, {}).items():
            if next_lanes:
                slots.append((row[(_to, next_to, _id if _id < len(next_lanes) else 0)], lane.length))
        for prev_from, to_dict in network.graph.items():
            if to_dict.get(_from):
                prev = _id if _id < len(to_dict[_from]) else 0
                slots.append((row[(prev_from, _from, prev)], -to_dict[_from][prev].length))
        found.append(slots)
    width = max(len(s) for s in found)
    search = np.full((len(found), width), -1, dtype=np.int64)
    offset = np.zeros((len(found), width))
    for i, slots in enumerate(found):
        for j, (lane_row, off) in enumerate(slots):
            search[i, j], offset[i, j] = lane_row, off
    return search, offset
