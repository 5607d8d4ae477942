"""What a scoring call needs about the world (NAVSIM's "metric cache").

- :class:`MapLayers`: the shapely polygons of a scene's map in NAVSIM's layers (built once per
  map and route);
- :class:`LayerView`: what of the map each frame's scorer sees (NAVSIM's metric cache: the
  drivable map within 100 m, the corrected route's lanes, PDM-Closed's centreline), for W
  frames at once;
- background boxes at every scored frame are :class:`scenarios.logs.Tracks`;
- :class:`ScoringWorld`: all of it, plus red-light states and ego history, for W frame-worlds
  side by side: one scoring call judges every proposal of a batch in its own frame.

NAVSIM holds 2 Hz logs and interpolates agents and lights to 10 Hz; our logs are 10 Hz, so
frames are the logged steps themselves.
"""

from __future__ import annotations

import dataclasses
import functools
import weakref
from collections.abc import Sequence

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
    """A scene's whole map in the layers NAVSIM's scorer queries; a :class:`LayerView` selects.

    Attributes:
        lane_ids: (L,) lane ids, in map order.
        lanes: (L,) lane and lane-connector polygons.
        lane_is_connector: (L,) bool, lane connectors (inside junctions).
        drivable: (D,) roadblock, intersection and car-park polygons.
        intersections: (I,) intersection polygons.
        signalled: (K,) connectors on the scene's route controlled by a light (TLC's candidates).
        signalled_groups: (K,) their light groups.
    """

    lane_ids: tuple[str, ...]
    lanes: np.ndarray
    lane_is_connector: np.ndarray
    drivable: np.ndarray
    intersections: np.ndarray
    signalled: np.ndarray
    signalled_groups: np.ndarray

    @functools.cached_property
    def lane_index(self) -> dict[str, int]:
        """Lane id -> row in :attr:`lanes`."""
        return {lane_id: i for i, lane_id in enumerate(self.lane_ids)}


@dataclasses.dataclass(frozen=True, eq=False)
class LayerView:
    """What of a map each of W frames sees.

    Attributes:
        lane_active: (W, L) bool, lanes in the frame's drivable map (lane tests use only these).
        lane_on_route: (W, L) bool, lanes on the frame's route (DDC).
        drivable_active: (W, D) bool, drivable polygons in the frame's drivable map (DAC).
        intersection_active: (W, I) bool, intersections in it (DDC, LK, TTC exemptions).
        centerlines: (W,) the frame's centreline (EP and LK), shapely LineStrings.
    """

    lane_active: np.ndarray
    lane_on_route: np.ndarray
    drivable_active: np.ndarray
    intersection_active: np.ndarray
    centerlines: np.ndarray

    @property
    def num_worlds(self) -> int:
        """W."""
        return int(self.lane_active.shape[0])

    @classmethod
    def stack(cls, views: Sequence[LayerView]) -> LayerView:
        """Views of the same map side by side."""
        return cls(*(np.concatenate([getattr(v, f.name) for v in views]) for f in dataclasses.fields(cls)))

    def take(self, rows: np.ndarray) -> LayerView:
        """The views of worlds ``rows``."""
        return LayerView(*(getattr(self, f.name)[rows] for f in dataclasses.fields(self)))


_LAYER_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def map_layers(roadmap: RoadMap, route: Route) -> MapLayers:
    """The map's layers with the route's signalled connectors (cached per map and route)."""
    per_map = _LAYER_CACHE.setdefault(roadmap, {})
    key = (route.roadblock_ids, route.lane_ids)
    if key not in per_map:
        per_map[key] = _build_layers(roadmap, route)
    return per_map[key]


def _build_layers(roadmap: RoadMap, route: Route) -> MapLayers:
    graph = road_graph(roadmap)
    lanes = roadmap.lanes
    blocks = set(route.roadblock_ids)
    route_lanes = set(route.lane_ids)
    signalled = [
        lane for lane in lanes if lane.is_intersection and lane.light_group >= 0 and lane.roadblock_id in blocks
    ]
    # NAVSIM's red-light polygons are every red on-route connector; keep those on the route's lane path first.
    signalled.sort(key=lambda lane: (lane.id not in route_lanes, graph.lanes[lane.id].index))
    return MapLayers(
        lane_ids=tuple(lane.id for lane in lanes),
        lanes=_object_array([graph.lanes[lane.id].polygon for lane in lanes]),
        lane_is_connector=np.array([lane.is_intersection for lane in lanes], dtype=bool),
        drivable=_object_array(graph.drivable_polygons),
        intersections=_object_array(graph.intersections),
        signalled=_object_array([graph.lanes[lane.id].polygon for lane in signalled]),
        signalled_groups=np.array([lane.light_group for lane in signalled], dtype=np.int64),
    )


def route_view(roadmap: RoadMap, route: Route) -> LayerView:
    """One world seeing the whole map, the lanes of the route's roadblocks on route and the route's centreline.

    What event detection and rewards read; the scorer uses PDM-Closed's frame views
    (:func:`metrics.pdm.planner.frame_context`).
    """
    layers = map_layers(roadmap, route)
    blocks = set(route.roadblock_ids)
    on_route = np.array([roadmap.lane(i).roadblock_id in blocks for i in layers.lane_ids], dtype=bool)
    return LayerView(
        lane_active=np.ones((1, len(layers.lanes)), dtype=bool),
        lane_on_route=on_route[None],
        drivable_active=np.ones((1, len(layers.drivable)), dtype=bool),
        intersection_active=np.ones((1, len(layers.intersections)), dtype=bool),
        centerlines=_object_array([shapely.LineString(route.centerline)]),
    )


def _object_array(items: list) -> np.ndarray:
    out = np.empty(len(items), dtype=object)
    out[:] = items
    return out


def remove_initial_overlaps(frames: Tracks, ego_state: np.ndarray) -> Tracks:
    """Drop every track whose box overlaps the ego box at frame 0 (NAVSIM's log-replay policy)."""
    ego = ego_polygon(ego_state[None])[0]
    hit = frames.valid[:, 0] & shapely.intersects(ego, shapely.polygons(frames.corners[:, 0]))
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
    """Everything the scorer reads, for W frame-worlds side by side (W = 1 for one frame).

    Proposal p of a scoring call is judged in world ``world_of[p]``; EP normalises the
    proposals of a world jointly (NAVSIM scores PDM-Closed and the agent together), and with
    ``ep_floor``, a normaliser contribution computed earlier (a cached reference).

    Attributes:
        layers: The scene's map (shared by every world).
        view: Per-world map selections and centrelines.
        frames: Background boxes: world w's agents are rows ``[w A, (w + 1) A)`` with
            ``A = frames.num_agents // W`` (padding rows invalid); frame 0 is the world's start.
        red: (W, F, K) bool, whether signalled connector k is red at frame f.
        history: (W, 14, 11) ego states at -1.5 .. -0.2 s for HC (zeros where absent).
        has_history: (W,) bool; a world without history scores HC = 1.
        world_of: (P,) int64 world of each proposal, or None: every proposal in world 0.
        ep_floor: (W,) metres every world's EP normaliser is at least (0: none).
        ep_floor_v1: (W,) the same for v1's EP (whose normaliser masks with NC and DAC only).
    """

    layers: MapLayers
    view: LayerView
    frames: Tracks
    red: np.ndarray
    history: np.ndarray
    has_history: np.ndarray
    world_of: np.ndarray | None = None
    ep_floor: np.ndarray | None = None
    ep_floor_v1: np.ndarray | None = None

    @property
    def num_worlds(self) -> int:
        """W."""
        return self.view.num_worlds

    @property
    def agents_per_world(self) -> int:
        """A, the rows of ``frames`` each world owns."""
        return self.frames.num_agents // self.num_worlds

    def worlds(self, num_proposals: int) -> np.ndarray:
        """(P,) the world of every proposal."""
        return np.zeros(num_proposals, dtype=np.int64) if self.world_of is None else self.world_of

    def block(self, field: str) -> np.ndarray:
        """(W, A, F) a per-step field of ``frames`` (x, y, heading, vx, vy, valid) by world."""
        values = getattr(self.frames, field)
        return values.reshape(self.num_worlds, self.agents_per_world, values.shape[1])

    @classmethod
    def single(
        cls, layers: MapLayers, view: LayerView, frames: Tracks, red: np.ndarray, history: np.ndarray | None
    ) -> ScoringWorld:
        """One world (history None: HC = 1)."""
        past = np.zeros((1, HISTORY_STEPS_HC, 11)) if history is None else np.asarray(history, dtype=np.float64)[None]
        return cls(layers, view, frames, np.asarray(red, dtype=bool)[None], past, np.array([history is not None]))

    @classmethod
    def stack(cls, worlds: Sequence[ScoringWorld]) -> ScoringWorld:
        """One-world worlds side by side (agents padded to the largest count).

        Worlds of different maps (the scenes of a batch) get one concatenated map; each world's
        view and red lights select only its own map's part of it.
        """
        rows = max(w.frames.num_agents for w in worlds)
        num_frames = max(w.frames.num_steps for w in worlds)
        frames = Tracks.concat_agents([_padded(w.frames, rows, num_frames) for w in worlds])
        red = [_pad_frames(w.red[0], num_frames) for w in worlds]
        views = [w.view for w in worlds]
        layers = worlds[0].layers
        if any(w.layers is not layers for w in worlds):
            layers, views, red = _joined_maps(worlds, red)
        return cls(
            layers=layers,
            view=LayerView.stack(views),
            frames=frames,
            red=np.stack(red),
            history=np.concatenate([w.history for w in worlds]),
            has_history=np.concatenate([w.has_history for w in worlds]),
        )

    def with_proposals(
        self, world_of: np.ndarray, ep_floor: np.ndarray | None = None, ep_floor_v1: np.ndarray | None = None
    ) -> ScoringWorld:
        """The same worlds with proposals assigned to them (and optional EP floors)."""
        world_of = np.asarray(world_of, dtype=np.int64)
        return dataclasses.replace(self, world_of=world_of, ep_floor=ep_floor, ep_floor_v1=ep_floor_v1)


def _padded(frames: Tracks, rows: int, num_frames: int) -> Tracks:
    """``frames`` with invalid agents and frames appended up to ``rows`` x ``num_frames``."""
    extra = rows - frames.num_agents
    grown = frames.window(0, num_frames) if num_frames != frames.num_steps else frames
    if extra == 0:
        return grown
    pad = {name: np.zeros(extra, dtype=getattr(grown, name).dtype) for name in ("ids", "agent_type")}
    pad |= {"length": np.ones(extra), "width": np.ones(extra)}
    pad |= {name: np.zeros((extra, num_frames)) for name in ("x", "y", "heading", "vx", "vy")}
    pad["valid"] = np.zeros((extra, num_frames), dtype=bool)
    return Tracks.concat_agents([grown, Tracks(**pad)])


_LAYER_FIELDS = ("lanes", "drivable", "intersections", "signalled")
_VIEW_OF = {
    "lanes": ("lane_active", "lane_on_route"),
    "drivable": ("drivable_active",),
    "intersections": ("intersection_active",),
}


def _joined_maps(worlds: Sequence[ScoringWorld], red: list[np.ndarray]) -> tuple[MapLayers, list[LayerView], list]:
    """The distinct maps of ``worlds`` concatenated, with every view and red array widened to them."""
    maps: list[MapLayers] = []
    for w in worlds:
        if not any(w.layers is m for m in maps):
            maps.append(w.layers)
    sizes = {field: [len(getattr(m, field)) for m in maps] for field in _LAYER_FIELDS}
    offsets = {field: np.concatenate([[0], np.cumsum(n)]) for field, n in sizes.items()}
    joined = MapLayers(
        lane_ids=tuple(i for m in maps for i in m.lane_ids),
        lanes=np.concatenate([m.lanes for m in maps]),
        lane_is_connector=np.concatenate([m.lane_is_connector for m in maps]),
        drivable=np.concatenate([m.drivable for m in maps]),
        intersections=np.concatenate([m.intersections for m in maps]),
        signalled=np.concatenate([m.signalled for m in maps]),
        signalled_groups=np.concatenate([m.signalled_groups for m in maps]),
    )
    views, widened_red = [], []
    for w, r in zip(worlds, red, strict=True):
        j = next(i for i, m in enumerate(maps) if w.layers is m)
        changes = {}
        for field, masks in _VIEW_OF.items():
            for mask in masks:
                wide = np.zeros((1, offsets[field][-1]), dtype=bool)
                wide[:, offsets[field][j] : offsets[field][j + 1]] = getattr(w.view, mask)
                changes[mask] = wide
        views.append(dataclasses.replace(w.view, **changes))
        wide_red = np.zeros((r.shape[0], offsets["signalled"][-1]), dtype=bool)
        wide_red[:, offsets["signalled"][j] : offsets["signalled"][j + 1]] = r
        widened_red.append(wide_red)
    return joined, views, widened_red


def _pad_frames(red: np.ndarray, num_frames: int) -> np.ndarray:
    """(F, K) red states held after their last frame up to ``num_frames``."""
    if red.shape[0] >= num_frames:
        return red[:num_frames]
    return np.concatenate([red, np.repeat(red[-1:], num_frames - red.shape[0], axis=0)])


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
    view: LayerView | None = None,
) -> ScoringWorld:
    """The one-world scoring world of ``scenario`` from ``start`` (default: its current index).

    Args:
        scenario: The scene.
        start: Step at which the plan starts.
        frames: Background frames from a traffic policy; default log replay with initial
            overlaps removed.
        num_frames: Frames to prepare (50 serves both v1 and v2).
        history: ``"log"`` for the logged past, None for none, or an explicit (14, 11) array.
        view: The frame's view of the map (PDM-Closed's context); default the whole map and route.
    """
    start = scenario.current_index if start is None else start
    layers = map_layers(scenario.roadmap, scenario.route)
    view = route_view(scenario.roadmap, scenario.route) if view is None else view
    start_state = scenario.ego.states[start]
    if frames is None:
        frames = remove_initial_overlaps(scenario.tracks.window(start, num_frames), start_state)
    past = ego_history(scenario, start) if isinstance(history, str) else history
    return ScoringWorld.single(layers, view, frames, red_lights(scenario, layers, start, frames.num_steps), past)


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
