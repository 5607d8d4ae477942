"""The road map: lanes with their graph, drivable-area polygons, stop lines and crosswalks.

Lane ids follow ``"<from>><to>><index>"`` and roadblock ids ``"<from>><to>"``: the lane graph of
highway-env, whose nodes are road junctions and whose edges hold parallel lanes. That naming is
what lets :mod:`scenarios.hwenv` rebuild an exact highway-env road network from a stored map.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
import weakref
from collections.abc import Callable, Mapping
from typing import TypeVar

import numpy as np

from scenarios.types import AreaLayer
from scenarios.validation import (
    ValidationError,
    check_array,
    check_finite_number,
    check_type,
    describe,
)

LANE_SHAPE_PARAMS = {"straight": 4, "sine": 7, "circular": 6, "polyline": 0}
"""Analytic lane shapes and their parameter counts.

- straight: (x0, y0, x1, y1)
- sine: (x0, y0, x1, y1, amplitude, pulsation, phase), a straight lane plus a lateral sine
- circular: (cx, cy, radius, start_phase, end_phase, clockwise) with highway-env's convention
  (``clockwise`` = 1 means the phase increases, i.e. counter-clockwise in the math frame)
- polyline: no parameters; the centreline is the geometry
"""


T = TypeVar("T")


@dataclasses.dataclass(frozen=True, eq=False)
class LaneShape:
    """Exact geometry of a lane, so simulators can rebuild it without polyline error.

    Attributes:
        kind: One of ``LANE_SHAPE_PARAMS``.
        params: Parameters for ``kind``, in metres and radians.
    """

    kind: str
    params: tuple[float, ...]

    def validate(self, field: str = "LaneShape") -> None:
        """Raise :class:`ValidationError` if the kind or parameter count is wrong."""
        if self.kind not in LANE_SHAPE_PARAMS:
            raise ValidationError(f"{field}.kind", f"one of {sorted(LANE_SHAPE_PARAMS)}", describe(self.kind))
        check_type(f"{field}.params", self.params, tuple)
        want = LANE_SHAPE_PARAMS[self.kind]
        if len(self.params) != want:
            raise ValidationError(f"{field}.params", f"{want} numbers for {self.kind}", f"{len(self.params)}")
        for i, p in enumerate(self.params):
            check_finite_number(f"{field}.params[{i}]", p)


@dataclasses.dataclass(frozen=True, eq=False)
class Lane:
    """One lane (a lane connector when ``is_intersection``).

    Attributes:
        id: Unique id, ``"<from>><to>><index>"``.
        centerline: (num_points, 2) float64 polyline in m, in driving direction.
        left_boundary: (num_points, 2) float64 polyline in m.
        right_boundary: (num_points, 2) float64 polyline in m.
        width: Lane width in m.
        speed_limit: Speed limit in m/s.
        predecessors: Ids of lanes that end where this one starts.
        successors: Ids of lanes that start where this one ends.
        roadblock_id: Id of the roadblock (group of parallel lanes), ``"<from>><to>"``.
        is_intersection: Whether the lane lies inside a junction (a lane connector).
        light_group: Traffic-light group controlling this connector, or -1.
        yields_to: Ids of lanes with right of way over this one where they cross or merge.
        shape: The exact geometry the centreline was sampled from.
    """

    id: str
    centerline: np.ndarray
    left_boundary: np.ndarray
    right_boundary: np.ndarray
    width: float
    speed_limit: float
    predecessors: tuple[str, ...]
    successors: tuple[str, ...]
    roadblock_id: str
    is_intersection: bool
    light_group: int
    yields_to: tuple[str, ...]
    shape: LaneShape

    def validate(self) -> None:
        """Raise :class:`ValidationError` on the first field that breaks the model."""
        f = f"Lane[{self.id}]"
        check_type(f"{f}.id", self.id, str)
        check_array(f"{f}.centerline", self.centerline, np.float64, (None, 2))
        n = self.centerline.shape[0]
        if n < 2:
            raise ValidationError(f"{f}.centerline", "at least 2 points", f"{n}")
        check_array(f"{f}.left_boundary", self.left_boundary, np.float64, (n, 2))
        check_array(f"{f}.right_boundary", self.right_boundary, np.float64, (n, 2))
        check_finite_number(f"{f}.width", self.width, minimum=0.5)
        check_finite_number(f"{f}.speed_limit", self.speed_limit, minimum=0.0)
        for name in ("predecessors", "successors", "yields_to"):
            value = getattr(self, name)
            check_type(f"{f}.{name}", value, tuple)
            for item in value:
                check_type(f"{f}.{name}[]", item, str)
        check_type(f"{f}.roadblock_id", self.roadblock_id, str)
        check_type(f"{f}.is_intersection", self.is_intersection, bool)
        check_type(f"{f}.light_group", self.light_group, int)
        check_type(f"{f}.shape", self.shape, LaneShape)
        self.shape.validate(f"{f}.shape")

    @functools.cached_property
    def polygon_coords(self) -> np.ndarray:
        """(2 * num_points, 2) ring of the lane area: left boundary then the right one reversed."""
        return np.concatenate([self.left_boundary, self.right_boundary[::-1]])

    @functools.cached_property
    def length(self) -> float:
        """Arc length of the centreline in m."""
        return float(np.sum(np.linalg.norm(np.diff(self.centerline, axis=0), axis=1)))


@dataclasses.dataclass(frozen=True, eq=False)
class MapArea:
    """A drivable-area polygon.

    Attributes:
        id: Unique id (the roadblock id for roadblock polygons).
        layer: Which NAVSIM layer the polygon belongs to.
        polygon: (num_points, 2) float64 exterior ring in m, not closed.
    """

    id: str
    layer: AreaLayer
    polygon: np.ndarray

    def validate(self) -> None:
        """Raise :class:`ValidationError` on a bad layer or ring."""
        f = f"MapArea[{self.id}]"
        check_type(f"{f}.id", self.id, str)
        if not isinstance(self.layer, AreaLayer):
            raise ValidationError(f"{f}.layer", f"one of {[a.value for a in AreaLayer]}", describe(self.layer))
        check_array(f"{f}.polygon", self.polygon, np.float64, (None, 2))
        if self.polygon.shape[0] < 3:
            raise ValidationError(f"{f}.polygon", "at least 3 points", f"{self.polygon.shape[0]}")


@dataclasses.dataclass(frozen=True, eq=False)
class StopLine:
    """Where traffic controlled by a light group must stop.

    Attributes:
        id: Unique id.
        light_group: The controlling traffic-light group.
        lane_id: The approach lane the line crosses.
        points: (2, 2) float64 segment in m, from the lane's left edge to its right edge.
        s: Arc length of the line along its lane in m.
    """

    id: str
    light_group: int
    lane_id: str
    points: np.ndarray
    s: float

    def validate(self) -> None:
        """Raise :class:`ValidationError` on a bad field."""
        f = f"StopLine[{self.id}]"
        check_type(f"{f}.id", self.id, str)
        check_type(f"{f}.light_group", self.light_group, int)
        check_type(f"{f}.lane_id", self.lane_id, str)
        check_array(f"{f}.points", self.points, np.float64, (2, 2))
        check_finite_number(f"{f}.s", self.s, minimum=0.0)


@dataclasses.dataclass(frozen=True, eq=False)
class Crosswalk:
    """A pedestrian crossing.

    Attributes:
        id: Unique id.
        polygon: (4, 2) float64 corners in m.
    """

    id: str
    polygon: np.ndarray

    def validate(self) -> None:
        """Raise :class:`ValidationError` on a bad field."""
        check_type(f"Crosswalk[{self.id}].id", self.id, str)
        check_array(f"Crosswalk[{self.id}].polygon", self.polygon, np.float64, (4, 2))


ROAD_LINE_KINDS = (
    "dashed_white",
    "solid_white",
    "dashed_yellow",
    "solid_yellow",
    "double_solid_yellow",
    "dash_solid_yellow",
    "other",
)
"""Painted line kinds of imported maps (py123d's ``RoadLineType`` names, lower case)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Walkway:
    """A sidewalk (imported maps only).

    Attributes:
        id: Unique id.
        polygon: (num_points, 2) float64 exterior ring in m, not closed.
    """

    id: str
    polygon: np.ndarray

    def validate(self) -> None:
        """Raise :class:`ValidationError` on a bad field."""
        check_type(f"Walkway[{self.id}].id", self.id, str)
        check_array(f"Walkway[{self.id}].polygon", self.polygon, np.float64, (None, 2))
        if self.polygon.shape[0] < 3:
            raise ValidationError(f"Walkway[{self.id}].polygon", "at least 3 points", f"{self.polygon.shape[0]}")


@dataclasses.dataclass(frozen=True, eq=False)
class RoadLine:
    """A painted road line (imported maps only; synthetic maps mark their lane boundaries).

    Attributes:
        id: Unique id.
        kind: One of ``ROAD_LINE_KINDS``.
        points: (num_points, 2) float64 polyline in m.
    """

    id: str
    kind: str
    points: np.ndarray

    def validate(self) -> None:
        """Raise :class:`ValidationError` on a bad field."""
        check_type(f"RoadLine[{self.id}].id", self.id, str)
        if self.kind not in ROAD_LINE_KINDS:
            raise ValidationError(f"RoadLine[{self.id}].kind", f"one of {list(ROAD_LINE_KINDS)}", describe(self.kind))
        check_array(f"RoadLine[{self.id}].points", self.points, np.float64, (None, 2))
        if self.points.shape[0] < 2:
            raise ValidationError(f"RoadLine[{self.id}].points", "at least 2 points", f"{self.points.shape[0]}")


@dataclasses.dataclass(frozen=True, eq=False)
class RoadMap:
    """Everything static about a scene's road.

    Attributes:
        lanes: All lanes and lane connectors.
        areas: Drivable-area polygons tagged by layer.
        stop_lines: Stop lines tied to traffic-light groups.
        crosswalks: Pedestrian crossings.
        walkways: Sidewalks (imported maps; empty on synthetic ones).
        road_lines: Painted lines by kind (imported maps; empty on synthetic ones).
    """

    lanes: tuple[Lane, ...]
    areas: tuple[MapArea, ...]
    stop_lines: tuple[StopLine, ...] = ()
    crosswalks: tuple[Crosswalk, ...] = ()
    walkways: tuple[Walkway, ...] = ()
    road_lines: tuple[RoadLine, ...] = ()

    HASHED_WHEN_PRESENT: typing.ClassVar[tuple[str, ...]] = ("walkways", "road_lines")
    """Fields added with imported maps: empty, they stay out of content hashes (and files), so
    every synthetic scene keeps the hash NAVSIM's fixtures are keyed by."""

    def validate(self) -> None:
        """Check every element and the references between them."""
        for name, kind in (
            ("lanes", Lane),
            ("areas", MapArea),
            ("stop_lines", StopLine),
            ("crosswalks", Crosswalk),
            ("walkways", Walkway),
            ("road_lines", RoadLine),
        ):
            items = getattr(self, name)
            check_type(f"RoadMap.{name}", items, tuple)
            for item in items:
                if not isinstance(item, kind):
                    raise ValidationError(f"RoadMap.{name}[]", kind.__name__, describe(item))
                item.validate()
            ids = [item.id for item in items]
            if len(set(ids)) != len(ids):
                dup = next(i for i in ids if ids.count(i) > 1)
                raise ValidationError(f"RoadMap.{name}", "unique ids", f"duplicate {dup!r}")
        if not self.lanes:
            raise ValidationError("RoadMap.lanes", "at least one lane", "none")
        self._validate_references()

    def _validate_references(self) -> None:
        known = self.lane_by_id
        for lane in self.lanes:
            for name in ("predecessors", "successors", "yields_to"):
                for other in getattr(lane, name):
                    if other not in known:
                        raise ValidationError(f"Lane[{lane.id}].{name}", "ids of lanes in the map", repr(other))
        for line in self.stop_lines:
            if line.lane_id not in known:
                raise ValidationError(f"StopLine[{line.id}].lane_id", "the id of a lane in the map", repr(line.lane_id))

    @functools.cached_property
    def lane_by_id(self) -> Mapping[str, Lane]:
        """Lanes keyed by id."""
        return {lane.id: lane for lane in self.lanes}

    def lane(self, lane_id: str) -> Lane:
        """Return the lane with ``lane_id``.

        Raises:
            KeyError: If no such lane exists, naming the closest ids.
        """
        try:
            return self.lane_by_id[lane_id]
        except KeyError:
            import difflib

            close = difflib.get_close_matches(lane_id, list(self.lane_by_id), n=3)
            raise KeyError(f"no lane {lane_id!r} in the map; did you mean {close}?") from None

    @functools.cached_property
    def light_groups(self) -> tuple[int, ...]:
        """Sorted ids of the light groups referenced by lanes or stop lines."""
        groups = {lane.light_group for lane in self.lanes if lane.light_group >= 0}
        groups |= {line.light_group for line in self.stop_lines}
        return tuple(sorted(groups))

    @functools.cached_property
    def bounds(self) -> tuple[float, float, float, float]:
        """(min_x, min_y, max_x, max_y) of all lane boundaries and areas in m."""
        pts = np.concatenate([lane.polygon_coords for lane in self.lanes] + [a.polygon for a in self.areas])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def per_map(build: Callable[[RoadMap], T]) -> Callable[[RoadMap], T]:
    """Memoise ``build(roadmap)`` per map object, weakly: an entry goes when its map does.

    The one cache for what is derived from a map alone (traffic tables, PDM's road graph,
    NAVSIM-IDM's lane segments), so each is built once per map however many frames use it.
    """
    cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    @functools.wraps(build)
    def cached(roadmap: RoadMap) -> T:
        found = cache.get(roadmap)
        if found is None:
            found = cache[roadmap] = build(roadmap)
        return found

    return cached
