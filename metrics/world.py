"""What a scoring call needs about the world (NAVSIM's "metric cache").

- :class:`MapLayers`: shapely polygons and STRtrees of a map and route, built once per scene;
- background boxes at every scored frame are :class:`scenarios.logs.Tracks` (a window of the
  log, or a traffic policy's frames);
- :class:`ScoringWorld`: both, plus red-light states, the ego's logged start and history.

NAVSIM holds 2 Hz logs and interpolates agents and lights to 10 Hz; our logs are 10 Hz, so
frames are the logged steps themselves.
"""

from __future__ import annotations

import dataclasses
import functools
import weakref

import numpy as np
import shapely

from metrics.pdm.graph import road_graph
from scenarios.geometry import box_corners
from scenarios.logs import Tracks
from scenarios.roadmap import RoadMap
from scenarios.scenario import Route, Scenario
from scenarios.types import EGO, SIM_DT, LightState

FRAMES_V2 = 41  # t = 0 .. 4.0 s
FRAMES_V1 = 50  # v1's TTC looks up to 0.9 s past the horizon
HISTORY_STEPS_HC = 14  # -1.5 .. -0.2 s at 0.1 s (NAVSIM_SCORING.md 3.8)


@dataclasses.dataclass(frozen=True, eq=False)
class MapLayers:
    """Map geometry in the layers NAVSIM's scorer queries.

    Attributes:
        lanes: (L,) lane and lane-connector polygons.
        lane_is_connector: (L,) bool, lane connectors (inside junctions).
        lane_on_route: (L,) bool, lanes of the route's roadblocks.
        drivable: (D,) roadblock, intersection and carpark polygons.
        intersections: (I,) intersection polygons.
        centerline: The route centreline.
        signalled: (K,) on-route connector polygons controlled by a light.
        signalled_groups: (K,) their light groups.
    """

    lanes: np.ndarray
    lane_is_connector: np.ndarray
    lane_on_route: np.ndarray
    drivable: np.ndarray
    intersections: np.ndarray
    centerline: shapely.LineString
    signalled: np.ndarray
    signalled_groups: np.ndarray

    @functools.cached_property
    def lane_tree(self) -> shapely.STRtree:
        """STRtree over :attr:`lanes`."""
        return shapely.STRtree(self.lanes)

    @functools.cached_property
    def drivable_tree(self) -> shapely.STRtree:
        """STRtree over :attr:`drivable`."""
        return shapely.STRtree(self.drivable)

    @functools.cached_property
    def intersection_tree(self) -> shapely.STRtree:
        """STRtree over :attr:`intersections`."""
        return shapely.STRtree(self.intersections)


_LAYER_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def map_layers(roadmap: RoadMap, route: Route) -> MapLayers:
    """The whole map's layers with the scene's route and route centreline (cached).

    What event detection and rewards read; the scorer uses PDM-Closed's frame layers
    (:func:`metrics.pdm.planner.frame_context`), which are limited to 100 m around the ego and
    follow the corrected route and PDM-Closed's centreline, as NAVSIM's metric cache does.
    """
    per_map = _LAYER_CACHE.setdefault(roadmap, {})
    key = (route.roadblock_ids, route.lane_ids, route.centerline.tobytes())
    if key not in per_map:
        graph = road_graph(roadmap)
        blocks = set(route.roadblock_ids)
        per_map[key] = build_layers(
            roadmap,
            route,
            lane_ids=[lane.id for lane in roadmap.lanes],
            on_route={lane.id for lane in roadmap.lanes if lane.roadblock_id in blocks},
            roadblock_polygons=[],
            intersections=graph.intersections,
            carparks=[],
            centerline=shapely.LineString(route.centerline),
            drivable=[shapely.Polygon(a.polygon) for a in roadmap.areas],
        )
    return per_map[key]


def build_layers(
    roadmap: RoadMap,
    route: Route,
    *,
    lane_ids: list[str],
    on_route: set[str],
    roadblock_polygons: list,
    intersections: list,
    carparks: list,
    centerline: shapely.LineString,
    drivable: list | None = None,
) -> MapLayers:
    """Map layers from chosen lanes and areas.

    Args:
        roadmap: The map.
        route: The scene's route: its signalled connectors are TLC's red-light candidates.
        lane_ids: Lanes and lane connectors, in drivable-map order.
        on_route: Lane ids that count as on route (DDC).
        roadblock_polygons: Roadblock areas (drivable).
        intersections: Intersection areas (drivable; DDC and LK exempt them).
        carparks: Car-park areas (drivable).
        centerline: The centreline EP and LK measure against.
        drivable: The drivable polygons, if not roadblocks + intersections + car parks.
    """
    graph = road_graph(roadmap)
    lanes = [graph.lanes[i] for i in lane_ids]
    by_id = roadmap.lane_by_id
    blocks = set(route.roadblock_ids)
    route_lanes = set(route.lane_ids)
    signalled = [
        lane for lane in roadmap.lanes if lane.is_intersection and lane.light_group >= 0 and lane.roadblock_id in blocks
    ]
    # NAVSIM's red-light polygons are every red on-route connector; keep those on the route's lane path first.
    signalled.sort(key=lambda lane: (lane.id not in route_lanes, graph.lanes[lane.id].index))
    area = roadblock_polygons + intersections + carparks if drivable is None else drivable
    return MapLayers(
        lanes=_object_array([lane.polygon for lane in lanes]),
        lane_is_connector=np.array([by_id[lane.id].is_intersection for lane in lanes], dtype=bool),
        lane_on_route=np.array([lane.id in on_route for lane in lanes], dtype=bool),
        drivable=_object_array(area),
        intersections=_object_array(intersections),
        centerline=centerline,
        signalled=_object_array([graph.lanes[lane.id].polygon for lane in signalled]),
        signalled_groups=np.array([lane.light_group for lane in signalled], dtype=np.int64),
    )


def _object_array(items: list) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    out[:] = items
    return out


def remove_initial_overlaps(frames: Tracks, ego_state: np.ndarray) -> Tracks:
    """Drop every track whose box overlaps the ego box at frame 0 (NAVSIM's log-replay policy)."""
    ego = ego_polygon(ego_state[None])[0]
    polys = frames.polygons[:, 0]
    hit = np.array([p is not None and shapely.intersects(ego, p) for p in polys], dtype=bool)
    return frames.without(np.flatnonzero(hit)) if hit.any() else frames


def constant_velocity_frames(frames: Tracks, num_frames: int) -> Tracks:
    """Agents valid at frame 0 moved at their frame-0 velocity (the env's one-shot step scores)."""
    keep = frames.valid[:, 0]
    t = np.arange(num_frames) * SIM_DT
    vx, vy = frames.vx[keep, :1], frames.vy[keep, :1]
    return Tracks(
        ids=frames.ids[keep],
        agent_type=frames.agent_type[keep],
        length=frames.length[keep],
        width=frames.width[keep],
        x=frames.x[keep, :1] + vx * t,
        y=frames.y[keep, :1] + vy * t,
        heading=np.repeat(frames.heading[keep, :1], num_frames, axis=1),
        vx=np.repeat(vx, num_frames, axis=1),
        vy=np.repeat(vy, num_frames, axis=1),
        valid=np.ones((int(keep.sum()), num_frames), dtype=bool),
    )


@dataclasses.dataclass(frozen=True, eq=False)
class ScoringWorld:
    """Everything the scorer reads for one scoring start.

    Attributes:
        layers: Map layers of the scene.
        frames: Background boxes, frame 0 at the start.
        red: (F, K) bool, whether on-route signalled connector k is red at frame f.
        start_state: (11,) logged ego state at the start (tracking starts from it).
        history: (14, 11) ego states at -1.5 .. -0.2 s for HC, or None (no history: HC = 1).
    """

    layers: MapLayers
    frames: Tracks
    red: np.ndarray
    start_state: np.ndarray
    history: np.ndarray | None


def red_lights(scenario: Scenario, layers: MapLayers, start: int, num_frames: int) -> np.ndarray:
    """(F, K) red states of the on-route signalled connectors from ``start`` (held after the log)."""
    steps = np.minimum(np.arange(start, start + num_frames), scenario.num_steps - 1)
    out = np.zeros((num_frames, len(layers.signalled_groups)), dtype=bool)
    for k, group in enumerate(layers.signalled_groups):
        row = np.flatnonzero(scenario.lights.group_ids == group)
        if row.size:
            out[:, k] = scenario.lights.states[row[0], steps] == LightState.RED
    return out


def ego_history(scenario: Scenario, start: int) -> np.ndarray | None:
    """Logged ego states at -1.5 .. -0.2 s before ``start`` with yaw rate and acceleration zeroed.

    NAVSIM's past states come from ``EgoStatus``, which has no angular velocity or acceleration.
    """
    first = start - 15
    if first < 0 or not scenario.ego.valid[first:start].all():
        return None
    history = scenario.ego.states[first : start - 1].copy()
    history[:, [9, 10]] = 0.0
    return history


def scoring_world(
    scenario: Scenario,
    start: int | None = None,
    *,
    frames: Tracks | None = None,
    num_frames: int = FRAMES_V1,
    history: np.ndarray | str | None = "log",
    layers: MapLayers | None = None,
) -> ScoringWorld:
    """The scoring world of ``scenario`` from ``start`` (default: its current index).

    Args:
        scenario: The scene.
        start: Step at which the plan starts.
        frames: Background frames from a traffic policy; default log replay with initial
            overlaps removed.
        num_frames: Frames to prepare (50 serves both v1 and v2).
        history: ``"log"`` for the logged past, None for none, or an explicit (14, 11) array.
        layers: The frame's map layers (PDM-Closed's context); default the whole map and route.
    """
    start = scenario.current_index if start is None else start
    layers = map_layers(scenario.roadmap, scenario.route) if layers is None else layers
    start_state = scenario.ego.states[start]
    if frames is None:
        frames = remove_initial_overlaps(scenario.tracks.window(start, num_frames), start_state)
    past = ego_history(scenario, start) if isinstance(history, str) else history
    return ScoringWorld(layers, frames, red_lights(scenario, layers, start, frames.num_steps), start_state, past)


def ego_corners(states: np.ndarray) -> np.ndarray:
    """(..., 4, 2) ego box corners (FL, RL, RR, FR) from rear-axle states (..., 11)."""
    c = EGO.rear_axle_to_center
    cx = states[..., 0] + c * np.cos(states[..., 2])
    cy = states[..., 1] + c * np.sin(states[..., 2])
    return box_corners(cx, cy, states[..., 2], EGO.length, EGO.width)


def ego_polygon(states: np.ndarray) -> np.ndarray:
    """(...) shapely ego boxes from rear-axle states (..., 11)."""
    return shapely.polygons(ego_corners(states))


def ego_centers(states: np.ndarray) -> np.ndarray:
    """(..., 2) ego box centres from rear-axle states."""
    c = EGO.rear_axle_to_center
    return np.stack([states[..., 0] + c * np.cos(states[..., 2]), states[..., 1] + c * np.sin(states[..., 2])], axis=-1)
