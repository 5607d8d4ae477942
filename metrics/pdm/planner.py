"""PDM-Closed as NAVSIM v2.2 builds it: NAVSIM_SCORING.md section 11, step by step.

``frame_context`` is what PDM-Closed derives from the map at a frame and hands to the scorer
(NAVSIM's metric cache: the corrected route, its lanes, the centreline, the drivable map);
``pdm_closed`` plans: fifteen IDM proposals (three paths x five target speeds) unrolled against
its own constant-velocity forecast, tracked by the LQR, scored without history, the best kept
and extended to 5 s.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from metrics.aggregate import epdms
from metrics.pdm.forecast import NUM_STEPS, Forecast, forecast, forecast_frames
from metrics.pdm.graph import (
    RoadGraph,
    centerline_lanes,
    correct_route,
    road_graph,
    starting_lane,
)
from metrics.pdm.path import PdmPath, join_baselines
from metrics.scorer import V2_METRICS, score_proposals
from metrics.world import FRAMES_V2, LayerView, ScoringWorld, ego_polygon, map_layers
from scenarios.kinematics import DEFAULT_LQR, LqrParameters, simulate_reference, tracking_start_state
from scenarios.logs import Tracks
from scenarios.roadmap import RoadMap
from scenarios.scenario import Route
from scenarios.types import EGO, SIM_DT, AgentType

LATERAL_OFFSETS = (0.0, -1.0, 1.0)  # NAVSIM's order: centreline, right, left
SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
MAP_RADIUS = 100.0  # m: half side of the drivable map's square around the ego box centre
PROPOSAL_STEPS = 40  # 4 s of proposals


@dataclasses.dataclass(frozen=True)
class IdmConfig:
    """PDM-Closed's IDM (NAVSIM_SCORING.md 11.1): exponent 10, as NAVSIM hard-codes it."""

    min_gap: float = 1.0
    headway: float = 1.5
    accel_max: float = 1.5
    decel_max: float = 3.0
    exponent: float = 10.0


@dataclasses.dataclass(frozen=True, eq=False)
class PdmContext:
    """What PDM-Closed derives from the map at one frame; the scorer reads the same (metric cache).

    Attributes:
        route: Corrected route roadblock ids.
        route_lanes: Their lane ids, in route order (the "on-route" lanes).
        starting_lane: The lane the centreline starts from.
        centerline: The centreline (EP and LK measure against it).
        view: The scorer's view of the map (one world): the drivable map within the 100 m square
            around the ego's box centre, the corrected route's lanes on route, the centreline.
    """

    route: tuple[str, ...]
    route_lanes: tuple[str, ...]
    starting_lane: str
    centerline: PdmPath
    view: LayerView


def _box_center(pose: np.ndarray) -> np.ndarray:
    c = EGO.rear_axle_to_center
    return np.array([pose[0] + c * np.cos(pose[2]), pose[1] + c * np.sin(pose[2])])


def _drivable_blocks(graph: RoadGraph, center: np.ndarray) -> tuple[list[str], list[str]]:
    """(roadblocks, connectors) of the drivable map: those meeting the 100 m square around ``center``."""
    blocks = [rb.id for rb in graph.proximal(center, MAP_RADIUS, connectors=False)]
    return blocks, [rb.id for rb in graph.proximal(center, MAP_RADIUS, connectors=True)]


def frame_context(roadmap: RoadMap, route: Route, ego_state: np.ndarray) -> PdmContext:
    """PDM-Closed's route, starting lane, centreline and drivable map for an ego at ``ego_state``."""
    graph = road_graph(roadmap)
    pose = np.asarray(ego_state[:3], dtype=np.float64)
    corrected = correct_route(graph, pose, route.roadblock_ids)
    route_lanes = graph.route_lanes(corrected)
    center = _box_center(pose)
    blocks, connectors = _drivable_blocks(graph, center)
    nearby_lanes = graph.route_lanes(blocks) + graph.route_lanes(connectors)
    footprint = ego_polygon(np.asarray(ego_state, dtype=np.float64)[None])[0]
    start = starting_lane(graph, pose, center, footprint, route_lanes, nearby_lanes)
    lanes = centerline_lanes(graph, start, corrected, route_lanes)
    centerline = join_baselines([graph.lanes[i].baseline for i in lanes])
    layers = map_layers(roadmap, route)
    square = shapely.box(center[0] - MAP_RADIUS, center[1] - MAP_RADIUS, center[0] + MAP_RADIUS, center[1] + MAP_RADIUS)
    view = LayerView(
        lane_active=np.isin(layers.lane_ids, nearby_lanes)[None],
        lane_on_route=np.isin(layers.lane_ids, route_lanes)[None],
        drivable_active=shapely.intersects(layers.drivable, square)[None],
        intersection_active=shapely.intersects(layers.intersections, square)[None].astype(bool),
        centerlines=np.array([centerline.linestring], dtype=object),
    )
    return PdmContext(tuple(corrected), tuple(route_lanes), start.id, centerline, view)


@dataclasses.dataclass(frozen=True, eq=False)
class PdmResult:
    """PDM-Closed's plan at one frame.

    Attributes:
        poses: (51, 3) the chosen proposal's rear-axle world poses at t = 0 .. 5 s (pose 0 is on
            its path at the ego's projection, not the ego's true pose). The scorer tracks the
            first 41 from the true ego state.
        velocities: (51,) its IDM speeds in m/s (NAVSIM's output carries none; these stay inside).
        states: (41, 11) the chosen proposal as PDM-Closed simulated it for its own score.
        proposal_poses: (15, 41, 3) every proposal.
        scores: (15,) PDM-Closed's internal scores (no history, no EC, against its forecast).
        best: Index of the chosen proposal: 5 x lateral index + speed-fraction index.
        speed_limit: The starting lane's limit the targets were taken from, m/s.
        context: Route, centreline and drivable map.
    """

    poses: np.ndarray
    velocities: np.ndarray
    states: np.ndarray
    proposal_poses: np.ndarray
    scores: np.ndarray
    best: int
    speed_limit: float
    context: PdmContext

    @property
    def reference_poses(self) -> np.ndarray:
        """(41, 3) what the scorer re-simulates: the output sampled at 0.1 s for 4 s."""
        return self.poses[:FRAMES_V2]


def red_light_polygons(roadmap: RoadMap, route_lanes: tuple[str, ...], light_state) -> list[shapely.Geometry]:
    """Polygons of the on-route signalled connectors that are red now (``light_state(group)`` is RED)."""
    graph = road_graph(roadmap)
    out = []
    for lane_id in route_lanes:
        lane = roadmap.lane(lane_id)
        if lane.light_group >= 0 and light_state(lane.light_group):
            out.append(graph.lanes[lane_id].polygon)
    return out


def pdm_closed(
    roadmap: RoadMap,
    route: Route,
    ego_state: np.ndarray,
    frames: Tracks,
    is_red,
    *,
    context: PdmContext | None = None,
    idm: IdmConfig = IdmConfig(),
    lqr: LqrParameters = DEFAULT_LQR,
) -> PdmResult:
    """Plan from ``ego_state`` among the t0 objects (frame 0 of ``frames``).

    Args:
        roadmap: The map.
        route: The scene's route (corrected here).
        ego_state: (11,) the true ego state at t0.
        frames: Background objects; only frame 0 is read.
        is_red: ``is_red(light_group) -> bool`` at t0 (held for the whole horizon).
        context: A precomputed :func:`frame_context` of the same frame.
        idm: IDM constants.
        lqr: Tracker constants for the proposals' simulation.
    """
    ctx = context if context is not None else frame_context(roadmap, route, ego_state)
    graph = road_graph(roadmap)
    # Our lanes always carry a limit; NAVSIM falls back to 15 m/s only where nuPlan has none.
    limit = graph.lanes[ctx.starting_lane].speed_limit
    targets = limit * np.asarray(SPEED_FRACTIONS)
    fc = forecast(frames, ego_state, red_light_polygons(roadmap, ctx.route_lanes, is_red))
    paths = [ctx.centerline if o == 0.0 else ctx.centerline.offset(o) for o in LATERAL_OFFSETS]
    unrolled = [_Unroll(path, ego_state, targets, fc, idm) for path in paths]
    proposals = np.concatenate([u.poses[:, : PROPOSAL_STEPS + 1] for u in unrolled])
    start = tracking_start_state(ego_state)
    states = simulate_reference(proposals, start, lqr)
    scores = _internal_scores(states, roadmap, route, ctx, fc, frames)
    best = int(np.argmax(scores))
    chosen = unrolled[best // len(targets)]
    chosen.extend(best % len(targets))
    j = best % len(targets)
    return PdmResult(
        poses=chosen.poses[j],
        velocities=chosen.v[j],
        states=states[best],
        proposal_poses=proposals,
        scores=scores,
        best=best,
        speed_limit=float(limit),
        context=ctx,
    )


def _internal_scores(
    states: np.ndarray, roadmap: RoadMap, route: Route, ctx: PdmContext, fc: Forecast, frames: Tracks
) -> np.ndarray:
    """(15,) NC DAC DDC TLC (5 EP + 5 TTC + 2 LK + 2 HC) / 14, HC = 1 (no history), vs the forecast."""
    red = np.array(fc.red_polygons, dtype=object)
    layers = dataclasses.replace(
        map_layers(roadmap, route), signalled=red, signalled_groups=np.full(len(red), -1, dtype=np.int64)
    )
    world = ScoringWorld.single(
        layers, ctx.view, forecast_frames(fc, frames, FRAMES_V2), np.ones((FRAMES_V2, len(red)), dtype=bool), None
    )
    results, _ = score_proposals(states, world, V2_METRICS)
    return epdms({name: results[name].value for name in V2_METRICS} | {"ec": None})


class _Unroll:
    """The IDM unrolled along one path for its five target speeds (NAVSIM's ``PDMGenerator``).

    Steps 1..40 run for all five proposals at once; :meth:`extend` runs the chosen one to 50.
    """

    def __init__(self, path: PdmPath, ego_state: np.ndarray, targets: np.ndarray, fc: Forecast, idm: IdmConfig):
        self.path, self.targets, self.fc, self.idm = path, targets, fc, idm
        n = len(targets)
        self.x = np.zeros((n, NUM_STEPS + 1))
        self.v = np.zeros((n, NUM_STEPS + 1))
        self.lead = np.zeros((n, NUM_STEPS + 1, 3))  # progress, velocity, rear length
        self.poses = np.zeros((n, NUM_STEPS + 1, 3))
        self.x[:, 0] = path.project(ego_state[0], ego_state[1])
        self.v[:, 0] = ego_state[3]
        self.poses[:, 0] = path.interpolate(self.x[0, 0])
        line = path.substring(self.x[0, 0], self.x[0, 0] + float(np.max(targets)) * NUM_STEPS * SIM_DT)
        self.corridor = line.buffer(EGO.width / 2, cap_style="square")
        # The IDM's constant denominator, and slices for the rows (views, where an index array
        # would copy): the unroll is most of a plan's time, in small numpy calls.
        self._comfort = 2.0 * np.sqrt(idm.accel_max * idm.decel_max)
        self._unroll(slice(0, n), range(1, PROPOSAL_STEPS + 1))

    def extend(self, j: int) -> None:
        """Continue proposal ``j`` alone to step 50 (the 5 s output)."""
        self._unroll(slice(j, j + 1), range(PROPOSAL_STEPS + 1, NUM_STEPS + 1))

    def _unroll(self, rows: slice, steps: range) -> None:
        # 0 / 0 and x / 0 in the IDM's terms (a zero target speed or gap) give NaN or inf, as in NAVSIM.
        with np.errstate(divide="ignore", invalid="ignore"):
            for k in steps:
                self._step(rows, k)

    def _step(self, rows: slice, k: int) -> None:
        if k % 2 == 0:
            self._lead_search(rows, k)
        else:
            self.lead[rows, k] = self.lead[rows, k - 1]
        x, v = self.x[rows, k - 1], self.v[rows, k - 1]
        lead = self.lead[rows, k]
        cfg = self.idm
        s_star = cfg.min_gap + v * cfg.headway + v * (v - lead[:, 1]) / self._comfort
        s_gap = np.maximum(lead[:, 0] - x - lead[:, 2], cfg.min_gap)
        accel = cfg.accel_max * (1.0 - (v / self.targets[rows]) ** cfg.exponent - (s_star / s_gap) ** 2)
        accel = np.minimum(np.maximum(accel, -cfg.decel_max), cfg.accel_max)  # np.clip's values, faster
        self.x[rows, k] = x + SIM_DT * v  # explicit Euler: the position uses the old speed
        self.v[rows, k] = v + SIM_DT * accel
        self.poses[rows, k] = self.path.interpolate(self.x[rows, k])

    def _lead_search(self, rows: slice, k: int) -> None:
        """NAVSIM's leading-object search at an even step; one record is reused across proposals.

        The record carries over from one proposal to the next (a red or absent lead leaves the
        previous proposal's speed, and the rear length once set stays), as NAVSIM's loop does;
        only the geometry (every proposal's box against every hit) is computed at once.
        """
        fc = self.fc
        polygons = fc.polygons(k)
        hits = np.flatnonzero(shapely.intersects(self.corridor, polygons) & ~fc.collided) if len(polygons) else _NONE
        progress = shapely.line_locate_point(self.path.linestring, shapely.points(fc.centroids(k)[hits]))
        ego_x = self.x[rows, k - 1]
        is_ahead = progress[None, :] > ego_x[:, None]  # (rows, hits)
        distances = np.full(is_ahead.shape, np.inf)
        if is_ahead.any():
            poses = self.poses[rows, k - 1]
            states = np.concatenate([poses, np.zeros((len(ego_x), 8))], axis=1)
            near = shapely.distance(ego_polygon(states)[:, None], polygons[hits][None, :])
            distances = np.where(is_ahead, near, np.inf)
        record = np.zeros(3)
        for i, j in enumerate(range(rows.start, rows.stop)):
            if is_ahead[i].any():
                pose = self.poses[j, k - 1]
                n = int(hits[int(np.argmin(distances[i]))])
                record[0] = ego_x[i] + float(np.min(distances[i]))
                if not fc.is_red[n]:
                    moving = fc.kind[n] != AgentType.STATIC  # static objects stand still
                    record[1] = fc.speed[n] * np.cos(_normalize(fc.heading[n] - pose[2])) if moving else 0.0
            else:
                record[0] = self.path.length
                record[2] = EGO.length / 2
            self.lead[j, k] = record


_NONE = np.zeros(0, dtype=np.int64)


def _normalize(angle: float) -> float:
    return float(np.arctan2(np.sin(angle), np.cos(angle)))
