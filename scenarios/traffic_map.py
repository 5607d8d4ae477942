"""A road map as reactive traffic reads it: lanes, roadblocks, stop lines and conflicts as arrays.

:class:`TrafficMap` is one map's tables, built once per map (cached); :class:`JointMap` puts the
maps of a batch side by side so that one array operation serves vehicles of many scenes. Lane
rows follow highway-env's graph order (see :mod:`scenarios.lane_arrays`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from highway_env.road.road import RoadNetwork

from scenarios.hwenv import build_conflicts, lane_id_of, network_from_roadmap
from scenarios.lane_arrays import LaneArrays, lane_arrays
from scenarios.roadmap import RoadMap, per_map


@dataclasses.dataclass(frozen=True, eq=False)
class TrafficMap:
    """One map's tables (rows are lanes in graph order).

    Attributes:
        network: The highway-env road network rebuilt from the map (graph queries: routes,
            next lanes).
        lanes: Lane geometry.
        row_of: (from, to, id) -> row.
        block_of: (from, to) -> roadblock number.
        block: (L,) each lane's roadblock; lane_number: (L,) its id in the roadblock;
            block_size: (L,) the roadblock's lane count.
        line: (L,) the stop line on each lane (-1: none; the map's last line on a lane wins, as
            ``TrafficControl`` keys them by lane); line_s: (K,) its arc length in m;
            line_group: (K,) its light group.
        conflicts: (L, C) conflicts of each lane (-1 padded); conflict_s: (Q,) arc length of the
            conflict point along the yielding lane in m; upstream: (Q, L) distance from each
            lane's start to the conflict point for the priority lane and its predecessors
            (NaN elsewhere), in m.
    """

    network: RoadNetwork
    lanes: LaneArrays
    row_of: dict
    block_of: dict
    block: np.ndarray
    lane_number: np.ndarray
    block_size: np.ndarray
    line: np.ndarray
    line_s: np.ndarray
    line_group: np.ndarray
    conflicts: np.ndarray
    conflict_s: np.ndarray
    upstream: np.ndarray

    @property
    def num_lanes(self) -> int:
        """Number of lanes."""
        return len(self.lanes.index)


@per_map
def traffic_map(roadmap: RoadMap) -> TrafficMap:
    """The tables of ``roadmap`` (built once per map object)."""
    network = network_from_roadmap(roadmap)
    lanes = lane_arrays(network)
    row_of = {index: i for i, index in enumerate(lanes.index)}
    block_of: dict = {}
    for _from, _to, _ in lanes.index:
        block_of.setdefault((_from, _to), len(block_of))
    block = np.array([block_of[(f, t)] for f, t, _ in lanes.index], dtype=np.int64)
    sizes = np.bincount(block)
    lines = {line.lane_id: line for line in roadmap.stop_lines}
    ids = [lane_id_of(index) for index in lanes.index]
    line = np.array([list(lines).index(i) if i in lines else -1 for i in ids], dtype=np.int64)
    conflicts, conflict_s, upstream = _conflict_tables(roadmap, ids)
    return TrafficMap(
        network=network,
        lanes=lanes,
        row_of=row_of,
        block_of=block_of,
        block=block,
        lane_number=np.array([i for _, _, i in lanes.index], dtype=np.int64),
        block_size=sizes[block],
        line=line,
        line_s=np.array([stop.s for stop in lines.values()], dtype=np.float64),
        line_group=np.array([stop.light_group for stop in lines.values()], dtype=np.int64),
        conflicts=conflicts,
        conflict_s=conflict_s,
        upstream=upstream,
    )


def _conflict_tables(roadmap: RoadMap, ids: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-of-way conflicts (``hwenv.build_conflicts``) as padded arrays."""
    found = build_conflicts(roadmap)
    row = {lane_id: i for i, lane_id in enumerate(ids)}
    width = max((len(c) for c in found.values()), default=0)
    conflicts = np.full((len(ids), max(width, 1)), -1, dtype=np.int64)
    conflict_s, upstream = [], []
    for lane_id, items in found.items():
        for j, conflict in enumerate(items):
            conflicts[row[lane_id], j] = len(conflict_s)
            conflict_s.append(conflict.s_self)
            distances = np.full(len(ids), np.nan)
            for other, distance in conflict.upstream:
                distances[row[other]] = distance
            upstream.append(distances)
    return conflicts, np.array(conflict_s, dtype=np.float64), np.array(upstream, dtype=np.float64).reshape(-1, len(ids))


@dataclasses.dataclass(frozen=True, eq=False)
class JointMap:
    """Several maps' tables side by side: lane, line and conflict numbers are global.

    Attributes:
        maps: The maps, each once.
        lanes: Every map's lanes (map ``m``'s rows start at ``lane_offset[m]``).
        lane_offset: (M,) first row of each map.
        map_lanes: (M, Lmax) each map's rows in graph order, -1 padded (closest-lane candidates).
        block, lane_number, block_size, line, conflicts: (L, ...) as in :class:`TrafficMap`,
            with global roadblock, line and conflict numbers; block_offset: (M,) first roadblock
            number of each map.
        line_s, line_group: (K,) every map's stop lines; line_offset: (M,) first line of each map.
        conflict_s: (Q,); upstream: (Q, Lmax) by lane row within the conflict's map.
        has_conflict: (L,) whether entering a lane means yielding to someone.
    """

    maps: tuple[TrafficMap, ...]
    lanes: LaneArrays
    lane_offset: np.ndarray
    map_lanes: np.ndarray
    block: np.ndarray
    block_offset: np.ndarray
    lane_number: np.ndarray
    block_size: np.ndarray
    line: np.ndarray
    line_s: np.ndarray
    line_group: np.ndarray
    line_offset: np.ndarray
    conflicts: np.ndarray
    conflict_s: np.ndarray
    upstream: np.ndarray
    has_conflict: np.ndarray


def join_maps(maps: list[TrafficMap]) -> JointMap:
    """One :class:`JointMap` of ``maps`` (each given once)."""
    lane_offset = np.cumsum([0] + [m.num_lanes for m in maps[:-1]]).astype(np.int64)
    line_offset = np.cumsum([0] + [len(m.line_s) for m in maps[:-1]]).astype(np.int64)
    block_offset = np.cumsum([0] + [int(m.block.max()) + 1 for m in maps[:-1]]).astype(np.int64)
    conflict_offset = np.cumsum([0] + [len(m.conflict_s) for m in maps[:-1]])
    widest = max(m.num_lanes for m in maps)
    map_lanes = np.full((len(maps), widest), -1, dtype=np.int64)
    for k, m in enumerate(maps):
        map_lanes[k, : m.num_lanes] = lane_offset[k] + np.arange(m.num_lanes)
    cwidth = max(m.conflicts.shape[1] for m in maps)
    conflicts = [
        np.where(c >= 0, c + o, -1)
        for c, o in zip(
            [np.pad(m.conflicts, ((0, 0), (0, cwidth - m.conflicts.shape[1])), constant_values=-1) for m in maps],
            conflict_offset,
            strict=True,
        )
    ]
    upstream = [np.pad(m.upstream, ((0, 0), (0, widest - m.num_lanes)), constant_values=np.nan) for m in maps]
    conflicts_all = np.concatenate(conflicts)
    return JointMap(
        maps=tuple(maps),
        lanes=LaneArrays.concat([m.lanes for m in maps]),
        lane_offset=lane_offset,
        map_lanes=map_lanes,
        block=np.concatenate([m.block + o for m, o in zip(maps, block_offset, strict=True)]),
        block_offset=block_offset,
        lane_number=np.concatenate([m.lane_number for m in maps]),
        block_size=np.concatenate([m.block_size for m in maps]),
        line=np.concatenate([np.where(m.line >= 0, m.line + o, -1) for m, o in zip(maps, line_offset, strict=True)]),
        line_s=np.concatenate([m.line_s for m in maps]),
        line_group=np.concatenate([m.line_group for m in maps]),
        line_offset=line_offset,
        conflicts=conflicts_all,
        conflict_s=np.concatenate([m.conflict_s for m in maps]),
        upstream=np.concatenate(upstream).reshape(-1, widest),
        has_conflict=(conflicts_all >= 0).any(axis=1),
    )
