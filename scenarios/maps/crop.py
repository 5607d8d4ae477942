"""Cut the part of a town a scene needs: a stand-alone :class:`~scenarios.roadmap.RoadMap`.

A scene keeps every roadblock with a lane within ``margin`` m of its region (the ego's route),
whole, so lane numbering and the lane graph stay intact; references to lanes left out are
dropped, which makes lanes at the crop's edge dead ends (traffic leaves there). Drivable areas,
walkways and road lines are clipped to the region's ``margin`` m buffer (a kept lane may reach
beyond it; traffic drives it, the ego never gets there in 8 s), crosswalks kept when they touch
it, stop lines with their lanes. A town (Town03: 417 lanes, 75 car parks, 314 walkways) is far too big
for one scene file; a crop 50 m around a 200 m route holds about 50 to 150 lanes.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from scenarios.maps.opendrive import TownMap
from scenarios.roadmap import MapArea, RoadLine, RoadMap, Walkway

MARGIN = 50.0  # m around the region whose roadblocks a scene keeps
SIMPLIFY = 0.05  # m: Douglas-Peucker tolerance on clipped area, walkway outlines (smaller files)


def crop(town: TownMap | RoadMap, region, margin: float = MARGIN) -> RoadMap:
    """The validated map of the roadblocks within ``margin`` m of ``region`` (a shapely geometry).

    ``town`` may also be a scene's map, cropped again (a walking scene keeps the part of its
    base's map around the walk).
    """
    zone = region.buffer(margin, quad_segs=4)
    touched = {lane.roadblock_id for lane in town.lanes if zone.intersects(shapely.LineString(lane.centerline))}
    lanes = [lane for lane in town.lanes if lane.roadblock_id in touched]
    kept = {lane.id for lane in lanes}
    lanes = [
        dataclasses.replace(
            lane,
            predecessors=tuple(i for i in lane.predecessors if i in kept),
            successors=tuple(i for i in lane.successors if i in kept),
            yields_to=tuple(i for i in lane.yields_to if i in kept),
        )
        for lane in lanes
    ]
    box = zone
    roadmap = RoadMap(
        lanes=tuple(lanes),
        areas=tuple(_clipped(town.areas, box, lambda a, ring, k: MapArea(_piece(a.id, k), a.layer, ring))),
        stop_lines=tuple(s for s in town.stop_lines if s.lane_id in kept),
        crosswalks=tuple(c for c in town.crosswalks if box.intersects(shapely.Polygon(c.polygon))),
        walkways=tuple(_clipped(town.walkways, box, lambda w, ring, k: Walkway(_piece(w.id, k), ring))),
        road_lines=tuple(_lines(town.road_lines, box)),
    )
    roadmap.validate()
    return roadmap


def _piece(name: str, k: int) -> str:
    return name if k == 0 else f"{name}/{k}"


def _clipped(items, box, make) -> list:
    """Each item's polygon clipped to ``box``, one item per hole-free piece (largest first)."""
    out = []
    for item in items:
        poly = shapely.Polygon(item.polygon)
        if not box.intersects(poly):
            continue
        clipped = poly if box.contains(poly) else shapely.make_valid(poly.intersection(box))
        parts = sorted(
            (p for p in shapely.get_parts(clipped) if p.geom_type == "Polygon" and p.area > 0.05), key=lambda p: -p.area
        )
        for k, part in enumerate(parts):
            ring = shapely.orient_polygons(shapely.simplify(shapely.Polygon(part.exterior), SIMPLIFY))
            out.append(make(item, np.round(np.asarray(ring.exterior.coords, dtype=np.float64)[:-1], 3), k))
    return out


def _lines(lines, box) -> list[RoadLine]:
    out = []
    for line in lines:
        geometry = shapely.LineString(line.points)
        if not box.intersects(geometry):
            continue
        clipped = geometry if box.contains(geometry) else geometry.intersection(box)
        for k, part in enumerate(
            p for p in shapely.get_parts(clipped) if p.geom_type == "LineString" and p.length > 0.5
        ):
            out.append(RoadLine(_piece(line.id, k), line.kind, np.round(np.asarray(part.coords, dtype=np.float64), 3)))
    return out
