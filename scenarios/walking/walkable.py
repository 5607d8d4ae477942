"""Where a walker may go on a town map, and the shortest collision-free way through it.

The walkable area is the union of the map's walkways (sidewalks) and crosswalks, closed
morphologically by ``CURB_GAP_M``: OpenDRIVE towns leave a gap of up to about 0.65 m between a
sidewalk polygon and the crosswalk that meets it (a curb lane), which a walker steps over.
Paths are searched on a grid over a window of the area (8-connected Dijkstra, scipy), then
shortened by string pulling so they are straight wherever the free space allows.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely
from scipy import sparse
from scipy.sparse import csgraph

from scenarios.roadmap import RoadMap
from scenarios.types import LightState

CURB_GAP_M = 0.7
"""Gaps narrower than twice this between walkways and crosswalks are bridged."""

GRID_RESOLUTION_M = 0.25
WALL_CLEARANCE_M = 0.4
"""A path keeps its centre this far inside the walkable area's edge."""


def walkable_area(roadmap: RoadMap) -> shapely.Geometry:
    """The walkable area of a map: walkways and crosswalks, curb gaps closed.

    Raises:
        ValueError: a map without walkways (the synthetic highway-env roads have none).
    """
    if not roadmap.walkways:
        raise ValueError("walkable_area: the map has no walkways (only imported town maps have them)")
    polygons = [shapely.Polygon(w.polygon).buffer(0) for w in roadmap.walkways]
    polygons += [shapely.Polygon(c.polygon).buffer(0) for c in roadmap.crosswalks]
    closed = shapely.union_all(polygons).buffer(CURB_GAP_M).buffer(-CURB_GAP_M)
    return shapely.make_valid(closed)


def crosswalk_polygons(roadmap: RoadMap) -> list[shapely.Polygon]:
    """The map's crosswalks as polygons, in map order."""
    return [shapely.Polygon(c.polygon) for c in roadmap.crosswalks]


@dataclasses.dataclass(frozen=True)
class WalkGrid:
    """Free cells of a window of the walkable area.

    Attributes:
        origin: (2,) metres, the centre of cell (0, 0).
        resolution: cell size in metres.
        free: (rows, cols) bool, cell centre free for a walker's centre; rows run along y.
        free_space: the free region as geometry (walkable area shrunk by the clearances, minus
            the inflated obstacles), for line-of-sight tests.
    """

    origin: np.ndarray
    resolution: float
    free: np.ndarray
    free_space: shapely.Geometry

    def cell_of(self, point: np.ndarray) -> tuple[int, int]:
        """(row, col) of the cell holding ``point``."""
        col, row = np.round((np.asarray(point) - self.origin) / self.resolution).astype(int)
        return int(row), int(col)

    def centre(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """(..., 2) metres, the centres of cells."""
        return self.origin + np.stack([col, row], axis=-1) * self.resolution


def free_space(area: shapely.Geometry, obstacles: list[shapely.Geometry], clearance: float) -> shapely.Geometry:
    """Where a walker's centre may be: inside the area by the wall clearance, away from obstacles."""
    space = area.buffer(-WALL_CLEARANCE_M)
    if obstacles:
        space = space.difference(shapely.union_all(obstacles).buffer(clearance))
    return space


def make_grid(space: shapely.Geometry, bounds: tuple[float, float, float, float]) -> WalkGrid:
    """Rasterise the free space over ``bounds`` (x0, y0, x1, y1) at ``GRID_RESOLUTION_M``."""
    x0, y0, x1, y1 = bounds
    cols = int(np.ceil((x1 - x0) / GRID_RESOLUTION_M)) + 1
    rows = int(np.ceil((y1 - y0) / GRID_RESOLUTION_M)) + 1
    xs = x0 + np.arange(cols) * GRID_RESOLUTION_M
    ys = y0 + np.arange(rows) * GRID_RESOLUTION_M
    gx, gy = np.meshgrid(xs, ys)
    shapely.prepare(space)
    free = shapely.contains_xy(space, gx, gy)
    return WalkGrid(np.array([x0, y0]), GRID_RESOLUTION_M, free, space)


def _shifted(array: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """The part of a (rows, cols) array whose cells have a neighbour at offset (dr, dc)."""
    rows, cols = array.shape
    return array[max(0, dr) : rows + min(0, dr), max(0, dc) : cols + min(0, dc)]


def _graph(grid: WalkGrid) -> sparse.csr_matrix:
    """8-connected graph over free cells (each edge once; searched undirected), weights in metres."""
    rows, cols = grid.free.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    sources, targets, weights = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        both = _shifted(grid.free, -dr, -dc) & _shifted(grid.free, dr, dc)
        sources.append(_shifted(index, -dr, -dc)[both])
        targets.append(_shifted(index, dr, dc)[both])
        weights.append(np.full(sources[-1].shape, np.hypot(dr, dc) * grid.resolution))
    size = rows * cols
    matrix = sparse.coo_matrix(
        (np.concatenate(weights), (np.concatenate(sources), np.concatenate(targets))), shape=(size, size)
    )
    return matrix.tocsr()


def distance_field(grid: WalkGrid, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic distances from ``start`` and shortest-path predecessors, both (rows, cols).

    Distances are in metres (inf where unreachable); predecessors are flat cell indices
    (-9999 where none).

    Raises:
        ValueError: ``start`` not in a free cell.
    """
    row, col = grid.cell_of(start)
    rows, cols = grid.free.shape
    if not (0 <= row < rows and 0 <= col < cols and grid.free[row, col]):
        raise ValueError(f"distance_field: start {np.round(start, 2).tolist()} is not in free walkable space")
    distance, predecessors = csgraph.dijkstra(
        _graph(grid), directed=False, indices=row * cols + col, return_predecessors=True
    )
    return distance.reshape(rows, cols), predecessors.reshape(rows, cols)


def grid_path(grid: WalkGrid, predecessors: np.ndarray, goal_cell: tuple[int, int]) -> np.ndarray:
    """(K, 2) metres: cell centres from the field's start to ``goal_cell``, via its predecessors."""
    cols = grid.free.shape[1]
    node = goal_cell[0] * cols + goal_cell[1]
    nodes = [node]
    flat = predecessors.ravel()
    while flat[node] >= 0:
        node = int(flat[node])
        nodes.append(node)
    nodes = np.array(nodes[::-1])
    return grid.centre(nodes // cols, nodes % cols)


def string_pull(path: np.ndarray, space: shapely.Geometry) -> np.ndarray:
    """(J, 2): the path's corners after greedy shortcuts that stay inside ``space``."""
    corners = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not space.covers(shapely.LineString([path[i], path[j]])):
            j -= 1
        corners.append(path[j])
        i = j
    return np.array(corners)


def resample(polyline: np.ndarray, spacing: float) -> np.ndarray:
    """(M, 2): points every ``spacing`` metres along the polyline, its end included."""
    segment = np.linalg.norm(np.diff(polyline, axis=0), axis=-1)
    s = np.concatenate([[0.0], np.cumsum(segment)])
    stations = np.append(np.arange(0.0, s[-1], spacing), s[-1])
    return np.stack([np.interp(stations, s, polyline[:, 0]), np.interp(stations, s, polyline[:, 1])], axis=-1)


STRAIGHT_DEG = 30.0
"""A connector turning less than this is a straight movement."""


def _turn(centerline: np.ndarray) -> float:
    """Degrees of heading change from a polyline's first segment to its last."""
    a, b = centerline[1] - centerline[0], centerline[-1] - centerline[-2]
    return float(np.degrees(np.arctan2(a[0] * b[1] - a[1] * b[0], a @ b)))


def pedestrian_red(roadmap: RoadMap, light_states: dict[int, np.ndarray], num_steps: int) -> np.ndarray:
    """(T, K) bool: whether each crosswalk's pedestrian light is red at each step.

    A crosswalk's pedestrians see green exactly when every signalised *straight* connector
    crossing it shows red to vehicles: the walk phase runs with the parallel traffic, and
    turning vehicles, which cross the walk on their own green, must yield (the expert walker
    waits for them; see :mod:`scenarios.walking.simulate`). A crosswalk no signalised
    straight connector crosses has no light: never red (the walker yields to vehicles there).

    Args:
        roadmap: the map; lanes whose centreline crosses a crosswalk polygon control it.
        light_states: group id -> (T,) int8 :class:`LightState` values.
        num_steps: T.
    """
    red = np.zeros((num_steps, len(roadmap.crosswalks)), dtype=bool)
    for k, polygon in enumerate(crosswalk_polygons(roadmap)):
        groups = {
            lane.light_group
            for lane in roadmap.lanes
            if lane.light_group >= 0
            and lane.light_group in light_states
            and abs(_turn(lane.centerline)) < STRAIGHT_DEG
            and shapely.LineString(lane.centerline).intersects(polygon)
        }
        for group in groups:
            red[:, k] |= light_states[group] != LightState.RED
    return red
