"""Polyline lanes with arc length: the lane shape of imported road networks (OpenDRIVE towns).

One set of formulas serves both the highway-env lane (:class:`PolylineLane`, driven by the
generator's IDM vehicles) and the vectorised lane tables (:mod:`scenarios.lane_arrays`, driven by
reactive traffic), so the two give the same answers to rounding:

- arc length ``s`` and lateral offset ``r`` (positive left) of a point come from the closest
  segment, its projection clamped to the segment except before the first and after the last
  vertex, where the lane extends straight (highway-env's lanes extrapolate the same way);
- the heading at ``s`` is interpolated between segment midpoints, so a steering controller that
  looks ahead along the lane sees no jumps at vertices;
- ``position(s, r)`` walks the segment holding ``s`` and steps ``r`` along its left normal.

Arrays may carry padding: segments at or beyond ``num_segments`` are ignored.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from highway_env.road.lane import AbstractLane, LineType


@dataclasses.dataclass(frozen=True, eq=False)
class PolylineTables:
    """Segment tables of one or many polylines (leading axes are lanes; P vertices, P - 1 segments).

    Attributes:
        vertices: (..., P, 2) vertices in m.
        direction: (..., P - 1, 2) unit direction of each segment.
        seg_length: (..., P - 1) segment lengths in m.
        cum: (..., P) arc length at each vertex in m.
        seg_heading: (..., P - 1) unwrapped segment headings in rad.
        seg_mid: (..., P - 1) arc length of each segment's midpoint in m.
        num_segments: (...) real segments per polyline.
        lower, upper: (..., P - 1) clamp bounds of the projection on each segment (-inf on the
            first, +inf on the last: the lane extends straight beyond its ends).
    """

    vertices: np.ndarray
    direction: np.ndarray
    seg_length: np.ndarray
    cum: np.ndarray
    seg_heading: np.ndarray
    seg_mid: np.ndarray
    num_segments: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def polyline_tables(vertices: np.ndarray) -> PolylineTables:
    """The tables of one polyline, (P, 2) with P >= 2 and no zero-length segment."""
    vertices = np.asarray(vertices, dtype=np.float64)
    delta = np.diff(vertices, axis=0)
    seg_length = np.hypot(delta[:, 0], delta[:, 1])
    if vertices.shape[0] < 2 or (seg_length <= 0.0).any():
        raise ValueError(f"a polyline lane needs >= 2 distinct consecutive points, got {vertices.shape[0]} points")
    cum = np.concatenate([[0.0], np.cumsum(seg_length)])
    lower = np.zeros(seg_length.shape)
    lower[0] = -np.inf
    upper = seg_length.copy()
    upper[-1] = np.inf
    return PolylineTables(
        vertices=vertices,
        direction=delta / seg_length[:, None],
        seg_length=seg_length,
        cum=cum,
        seg_heading=np.unwrap(np.arctan2(delta[:, 1], delta[:, 0])),
        seg_mid=cum[:-1] + seg_length / 2.0,
        num_segments=np.array(len(seg_length)),
        lower=lower,
        upper=upper,
    )


def pad_tables(tables: list[PolylineTables], width: int | None = None) -> PolylineTables:
    """Many polylines in one padded table with ``width`` vertices (default: the longest).

    Padding repeats each polyline's last vertex; padded segments are masked by ``num_segments``.
    """
    width = width or max(t.vertices.shape[0] for t in tables)

    def pad(a: np.ndarray, n: int) -> np.ndarray:
        extra = n - a.shape[0]
        return np.concatenate([a, np.repeat(a[-1:], extra, axis=0)]) if extra > 0 else a

    return PolylineTables(
        vertices=np.stack([pad(t.vertices, width) for t in tables]),
        direction=np.stack([pad(t.direction, width - 1) for t in tables]),
        seg_length=np.stack([pad(t.seg_length, width - 1) for t in tables]),
        cum=np.stack([pad(t.cum, width) for t in tables]),
        seg_heading=np.stack([pad(t.seg_heading, width - 1) for t in tables]),
        seg_mid=np.stack([pad(t.seg_mid, width - 1) for t in tables]),
        num_segments=np.array([int(t.num_segments) for t in tables], dtype=np.int64),
        lower=np.stack([pad(t.lower, width - 1) for t in tables]),
        upper=np.stack([pad(t.upper, width - 1) for t in tables]),
    )


def _pick(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``values[..., index]`` per leading position (``index`` has ``values``' leading shape)."""
    return np.take_along_axis(values, index[..., None], axis=-1)[..., 0]


def project(t: PolylineTables, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, r) of ``points`` (..., 2) on the polylines of ``t`` (leading axes broadcast)."""
    segs = t.direction.shape[-2]
    delta = points[..., None, :] - t.vertices[..., :-1, :]
    along = delta[..., 0] * t.direction[..., 0] + delta[..., 1] * t.direction[..., 1]
    k = np.arange(segs)
    last = np.asarray(t.num_segments)[..., None] - 1
    lower = np.where(k == 0, -np.inf, 0.0)
    upper = np.where(k == last, np.inf, t.seg_length)
    clamped = np.minimum(np.maximum(along, lower), upper)
    foot_x = delta[..., 0] - clamped * t.direction[..., 0]
    foot_y = delta[..., 1] - clamped * t.direction[..., 1]
    distance = np.where(k <= last, foot_x * foot_x + foot_y * foot_y, np.inf)
    best = np.argmin(distance, axis=-1)
    shape = distance.shape
    cum = _pick(np.broadcast_to(t.cum[..., :-1], shape), best)
    dx = _pick(np.broadcast_to(t.direction[..., 0], shape), best)
    dy = _pick(np.broadcast_to(t.direction[..., 1], shape), best)
    return _finish(
        cum,
        _pick(along, best),
        _pick(clamped, best),
        _pick(distance, best),
        dx,
        dy,
        _pick(delta[..., 0], best),
        _pick(delta[..., 1], best),
    )


def _finish(cum, along, clamped, distance, dx, dy, px, py) -> tuple[np.ndarray, np.ndarray]:
    """(s, r) from the closest segment's quantities.

    ``r`` is the offset from the segment's line where the projection falls on the segment (or
    beyond the lane's ends), else the signed distance to the vertex it was clamped to: beyond a
    bend's outer vertex the line offset understates how far the point is, and a far lane could
    win the closest-lane search with it. So ``|r| + overshoot`` never falls below the point's
    distance to the lane, which makes pruning that search by bounding boxes exact.
    """
    cross = dx * py - dy * px
    r = np.where(along == clamped, cross, np.copysign(np.sqrt(distance), cross))
    return cum + clamped, r


def project_one(t: PolylineTables, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project` for one unpadded polyline and (N, 2) points, with plain indexing (fast)."""
    delta = points[:, None, :] - t.vertices[None, :-1, :]
    along = delta[..., 0] * t.direction[:, 0] + delta[..., 1] * t.direction[:, 1]
    clamped = np.minimum(np.maximum(along, t.lower), t.upper)
    foot_x = delta[..., 0] - clamped * t.direction[:, 0]
    foot_y = delta[..., 1] - clamped * t.direction[:, 1]
    distance = foot_x * foot_x + foot_y * foot_y
    best = np.argmin(distance, axis=-1)
    rows = np.arange(len(points))
    return _finish(
        t.cum[best],
        along[rows, best],
        clamped[rows, best],
        distance[rows, best],
        t.direction[best, 0],
        t.direction[best, 1],
        delta[rows, best, 0],
        delta[rows, best, 1],
    )


def heading_one(t: PolylineTables, s: float) -> float:
    """:func:`heading_at` for one unpadded polyline and one arc length (fast)."""
    last = int(t.num_segments) - 1
    upper = min(int(np.count_nonzero(t.seg_mid <= s)), last)
    lower = max(upper - 1, 0)
    m0, m1 = t.seg_mid[lower], t.seg_mid[upper]
    h0, h1 = t.seg_heading[lower], t.seg_heading[upper]
    if upper <= lower:
        return float(h0)
    span = m1 - m0 if m1 > m0 else 1.0
    weight = min(max((s - m0) / span, 0.0), 1.0)
    return float(h0 + weight * (h1 - h0))


def heading_at(t: PolylineTables, s: np.ndarray) -> np.ndarray:
    """Heading at arc length ``s``, interpolated between segment midpoints (clamped at the ends)."""
    s = np.asarray(s, dtype=np.float64)
    last = np.asarray(t.num_segments) - 1
    mid = np.where(np.arange(t.seg_mid.shape[-1]) <= last[..., None], t.seg_mid, np.inf)
    upper = np.minimum((mid <= s[..., None]).sum(axis=-1), last)
    lower = np.maximum(upper - 1, 0)
    m0, m1 = (
        _pick(np.broadcast_to(mid, s.shape + mid.shape[-1:]), lower),
        _pick(np.broadcast_to(mid, s.shape + mid.shape[-1:]), upper),
    )
    h0 = _pick(np.broadcast_to(t.seg_heading, s.shape + mid.shape[-1:]), lower)
    h1 = _pick(np.broadcast_to(t.seg_heading, s.shape + mid.shape[-1:]), upper)
    span = np.where(m1 > m0, m1 - m0, 1.0)
    weight = np.clip((s - m0) / span, 0.0, 1.0)
    return np.where(upper > lower, h0 + weight * (h1 - h0), h0)


def position(t: PolylineTables, s: np.ndarray, r: np.ndarray) -> np.ndarray:
    """World points (..., 2) at arc length ``s`` and lateral offset ``r`` (positive left)."""
    s = np.asarray(s, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    last = np.asarray(t.num_segments) - 1
    inner = t.cum[..., 1:-1]
    seg = np.minimum((inner <= s[..., None]).sum(axis=-1), last) if inner.shape[-1] else np.zeros(s.shape, int)
    shape = s.shape + t.cum.shape[-1:]
    start = np.stack([_pick(np.broadcast_to(t.vertices[..., i], shape), seg) for i in (0, 1)], axis=-1)
    dshape = s.shape + t.direction.shape[-2:-1]
    dx = _pick(np.broadcast_to(t.direction[..., 0], dshape), seg)
    dy = _pick(np.broadcast_to(t.direction[..., 1], dshape), seg)
    along = s - _pick(np.broadcast_to(t.cum, shape), seg)
    return start + np.stack([along * dx - r * dy, along * dy + r * dx], axis=-1)


class PolylineLane(AbstractLane):
    """A highway-env lane along a polyline centreline of constant width.

    Args:
        centerline: (P, 2) vertices in m, in driving direction.
        width: Lane width in m.
        speed_limit: Speed limit in m/s.
        line_types: highway-env line types (left, right), for its renderer.
        forbidden: Whether background traffic may not change into the lane.
    """

    def __init__(
        self,
        centerline: np.ndarray,
        width: float = AbstractLane.DEFAULT_WIDTH,
        speed_limit: float = 20.0,
        line_types: tuple[LineType, LineType] | None = None,
        forbidden: bool = False,
        priority: int = 0,
    ) -> None:
        self.tables = polyline_tables(centerline)
        t = self.tables
        # Plain floats for the one-point projection highway-env asks for several times per
        # vehicle and step: a Python loop over a few segments beats numpy's per-call overhead
        # and does the same IEEE operations in the same order (the same bits as ``project``).
        self._segments = [
            tuple(float(v) for v in row)
            for row in np.column_stack([t.vertices[:-1], t.direction, t.lower, t.upper, t.cum[:-1]])
        ]
        self.width = float(width)
        self.length = float(self.tables.cum[-1])
        self.speed_limit = speed_limit
        self.line_types = line_types or (LineType.STRIPED, LineType.STRIPED)
        self.forbidden = forbidden
        self.priority = priority

    @property
    def centerline(self) -> np.ndarray:
        """(P, 2) vertices in m."""
        return self.tables.vertices

    def position(self, longitudinal: float, lateral: float) -> np.ndarray:
        """World point at arc length ``longitudinal`` and offset ``lateral`` (left positive)."""
        return position(self.tables, np.array(float(longitudinal)), np.array(float(lateral)))

    def heading_at(self, longitudinal: float) -> float:
        """Lane heading in rad at arc length ``longitudinal``."""
        return heading_one(self.tables, float(longitudinal))

    def width_at(self, longitudinal: float) -> float:
        """Lane width in m (constant)."""
        return self.width

    def local_coordinates(self, position: np.ndarray) -> tuple[float, float]:
        """(arc length, lateral offset) of a world point."""
        x, y = float(position[0]), float(position[1])
        best, found = np.inf, (0.0, 0.0, 0.0, 0.0, 0.0)
        for x0, y0, dx, dy, lower, upper, cum in self._segments:
            ex, ey = x - x0, y - y0
            along = ex * dx + ey * dy
            clamped = min(max(along, lower), upper)
            fx, fy = ex - clamped * dx, ey - clamped * dy
            distance = fx * fx + fy * fy
            if distance < best:
                best, found = distance, (cum, along, clamped, dx * ey - dy * ex, distance)
        cum, along, clamped, cross, distance = found
        r = cross if along == clamped else math.copysign(math.sqrt(distance), cross)
        return cum + clamped, r

    def local_coordinates_many(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(arc length, lateral offset) of (N, 2) world points."""
        return project_one(self.tables, np.asarray(points, dtype=np.float64).reshape(-1, 2))
