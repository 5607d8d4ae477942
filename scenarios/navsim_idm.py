"""NAVSIM v2.2's reactive traffic (``NavsimIDMTrafficAgents``), as ``NAVSIM_REACTIVE_TRAFFIC.md`` specifies it.

Every logged vehicle present at the start is snapped onto its starting lane (or, inside a
junction, lane connector) and driven by nuPlan's IDM along that one segment, reacting to the
simulated ego and to the other IDM vehicles; nothing else moves with it. Its quirks are kept
on purpose, because NAVSIM's two-stage numbers are produced with them: agents drive only their
starting segment and stop before its second-to-last vertex (Q1, Q2), the headway counts twice
(Q3), a segment without a limit inherits the previous agent's (Q4), a follower's stretched
footprint can brake its leader (Q5), the ego's speed is a magnitude (Q6), the starting segment
is chosen by the unwrapped heading difference (Q7), the ego box is centred on its rear axle (Q8),
red lights are ignored and pedestrians, bicycles and static objects replay the log unseen (Q12).

The constants differ from this project's own reactive drivers (``scenarios.reactive``): target
speed 10 m/s only as a fallback for the lane limit, minimum gap 1.0 m, accelerations 1.0 and
2.0 m/s^2; see docs/design-notes.md.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from scenarios.geometry import box_corners, wrap_angle
from scenarios.logs import Tracks
from scenarios.reactive import extrapolated
from scenarios.roadmap import RoadMap, per_map
from scenarios.scenario import Scenario
from scenarios.types import EGO, SIM_DT, AgentType, AreaLayer


@dataclasses.dataclass(frozen=True)
class NavsimIdmParameters:
    """The ``reactive`` policy's configuration (NAVSIM_REACTIVE_TRAFFIC.md section 0).

    Attributes:
        target_velocity: m/s, the fallback when no lane limit is known.
        min_gap: s0 in m.
        headway: T in s (in the IDM law and in the projected footprint).
        accel_max: a in m/s^2.
        decel_max: b in m/s^2 (comfort term and lower clamp).
        exponent: The IDM's free-road exponent (hard-coded 4 in nuPlan).
        radius: Agents farther than this from the ego's rear axle are removed, m.
        snap_threshold: Vehicles farther than this from their lane's baseline are not simulated, m.
        heading_lookahead: m along a baseline for the heading of its nearest pose.
        parked_speed: Below this log speed a vehicle counts as stationary, m/s.
    """

    target_velocity: float = 10.0
    min_gap: float = 1.0
    headway: float = 1.5
    accel_max: float = 1.0
    decel_max: float = 2.0
    exponent: float = 4.0
    radius: float = 100.0
    snap_threshold: float = 3.0
    heading_lookahead: float = 0.5
    parked_speed: float = 0.1


DEFAULT_NAVSIM_IDM = NavsimIdmParameters()


# ---- the map as nuPlan's IDM reads it ----------------------------------------------------------


class _Segments:
    """Lanes and connectors with their baselines and polygons, and the intersection areas (per map)."""

    def __init__(self, roadmap: RoadMap) -> None:
        self.lanes = roadmap.lanes
        self.polygons = [shapely.Polygon(lane.polygon_coords) for lane in roadmap.lanes]
        self.baselines = [shapely.LineString(lane.centerline) for lane in roadmap.lanes]
        self.is_connector = np.array([lane.is_intersection for lane in roadmap.lanes], dtype=bool)
        self.intersections = [shapely.Polygon(a.polygon) for a in roadmap.areas if a.layer is AreaLayer.INTERSECTION]
        for polygon in (*self.polygons, *self.intersections):
            shapely.prepare(polygon)

    def containing(self, point: shapely.Point, connectors: bool) -> list[int]:
        """Lanes (or connectors) whose polygon contains ``point``."""
        return [
            i for i, poly in enumerate(self.polygons) if self.is_connector[i] == connectors and poly.contains(point)
        ]

    def in_intersection(self, point: shapely.Point) -> bool:
        """Whether ``point`` lies in an intersection area."""
        return any(poly.contains(point) for poly in self.intersections)

    def nearest_pose(self, index: int, point: shapely.Point, lookahead: float) -> tuple[float, np.ndarray, float]:
        """(arc length, nearest point, heading) on a baseline; the heading looks ``lookahead`` m ahead."""
        line = self.baselines[index]
        s = line.project(point)
        p1 = np.array(line.interpolate(s).coords[0])
        p2 = np.array(line.interpolate(s + lookahead).coords[0])
        if np.array_equal(p1, p2):  # at the end of the baseline: look back instead
            p0 = np.array(line.interpolate(s - lookahead).coords[0])
            heading = np.arctan2(p1[1] - p0[1], p1[0] - p0[0])
        else:
            heading = np.arctan2(p2[1] - p1[1], p2[0] - p1[0])
        return float(s), p1, float(heading)


@per_map
def _segments(roadmap: RoadMap) -> _Segments:
    return _Segments(roadmap)


def starting_segment(
    segments: _Segments, center: np.ndarray, heading: float, lookahead: float
) -> tuple[int, float, np.ndarray, float] | None:
    """The starting segment as nuPlan's ``get_starting_segment`` finds it.

    Returns (lane index, arc length, nearest baseline point, its heading) or None.

    A centre inside a lane polygon picks among those lanes; else, inside an intersection, among
    the connectors containing it; the smallest raw (unwrapped) heading difference wins (Q7).
    """
    point = shapely.Point(center[0], center[1])
    candidates = segments.containing(point, connectors=False)
    if not candidates and segments.in_intersection(point):
        candidates = segments.containing(point, connectors=True)
    if not candidates:
        return None
    poses = [segments.nearest_pose(i, point, lookahead) for i in candidates]
    best = int(np.argmin([abs(pose[2] - heading) for pose in poses]))
    return candidates[best], *poses[best]


# ---- one IDM vehicle's path --------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class _Path:
    """nuPlan's ``InterpolatedPath`` of a baseline: repeated vertices and the last vertex dropped (Q2)."""

    progress: np.ndarray  # (N,)
    points: np.ndarray  # (N, 2)
    headings: np.ndarray  # (N,) unwrapped

    @classmethod
    def of_baseline(cls, centerline: np.ndarray) -> _Path:
        d = np.hypot(np.diff(centerline[:, 0]), np.diff(centerline[:, 1]))
        progress = np.concatenate([[0.0], np.cumsum(d)])
        heading = np.arctan2(np.diff(centerline[:, 1]), np.diff(centerline[:, 0]))
        heading = np.append(heading, heading[-1])
        keep = ~np.isclose(d, 0.0)  # zip with the diffs: the final vertex never survives
        return cls(progress[:-1][keep], centerline[:-1][keep], np.unwrap(heading[:-1][keep]))

    @property
    def end(self) -> float:
        return float(self.progress[-1])

    def clamp(self, s: float) -> float:
        return float(np.clip(s, self.progress[0], self.progress[-1]))

    def pose(self, s: float) -> tuple[float, float, float]:
        """(x, y, heading) at progress ``s`` (clamped)."""
        s = self.clamp(s)
        x = float(np.interp(s, self.progress, self.points[:, 0]))
        y = float(np.interp(s, self.progress, self.points[:, 1]))
        h = float(np.interp(s, self.progress, self.headings))
        return x, y, float(np.arctan2(np.sin(h), np.cos(h)))

    def line(self, start: float, end: float) -> shapely.LineString:
        """The path between two progress values (both clamped); the last two vertices if empty."""
        start, end = self.clamp(start), self.clamp(end)
        if end <= start or len(self.progress) < 2:
            pts = self.points[-2:] if len(self.points) >= 2 else np.vstack([self.points, self.points + 1e-6])
            return shapely.LineString(pts)
        inner = self.points[(self.progress > start) & (self.progress < end)]
        ends = [self.pose(start)[:2], self.pose(end)[:2]]
        return shapely.LineString(np.vstack([ends[0], inner, ends[1]]))


@dataclasses.dataclass
class _Agent:
    row: int
    lane: int
    path: _Path
    progress: float
    speed: float
    target: float
    length: float
    width: float
    geometry: shapely.Geometry


def _box(x: float, y: float, heading: float, length: float, width: float) -> shapely.Polygon:
    return shapely.Polygon(box_corners(x, y, heading, length, width))


class NavsimIdmTraffic:
    """NAVSIM's reactive IDM traffic from log step ``start``.

    Args:
        scenario: The scene.
        start: Log step of frame 0.
        ego_state: (11,) the true ego state at ``start`` (vehicles snapped onto it are dropped).
        initial: Agent states at ``start`` (a one-step ``Tracks``; default: the log's); a closed-loop stage 2 passes the
            states stage 1 reached.
        params: The policy's constants.
    """

    def __init__(
        self,
        scenario: Scenario,
        start: int,
        ego_state: np.ndarray,
        initial: Tracks | None = None,
        params: NavsimIdmParameters = DEFAULT_NAVSIM_IDM,
    ) -> None:
        self.scenario, self.params, self.step_index = scenario, params, start
        self.initial = initial if initial is not None else scenario.tracks.at(start)
        self.state = self.initial
        self._segments = _segments(scenario.roadmap)
        self._k = 0
        self.agents: list[_Agent] = []
        self._lateral: dict[int, float | None] = {}
        self._t0_boxes: dict[int, shapely.Polygon] = {}
        self._build(np.asarray(ego_state, dtype=np.float64))

    # -- construction (section 1) --------------------------------------------------------------

    def _vehicles(self) -> list[int]:
        t = self.scenario.tracks
        return [int(r) for r in np.flatnonzero(self.initial.valid[:, 0]) if t.agent_type[r] == AgentType.VEHICLE]

    def _build(self, ego_state: np.ndarray) -> None:
        t, s0, p = self.scenario.tracks, self.initial, self.params
        occupied = [_true_ego_box(ego_state)]
        target = p.target_velocity
        for row in self._vehicles():
            if not (np.isfinite(s0.vx[row, 0]) and np.isfinite(s0.vy[row, 0])):
                raise ValueError(
                    f"{self.scenario.id}: track {t.ids[row]} has no finite velocity at step {self.step_index}"
                )
            found = starting_segment(
                self._segments, np.array([s0.x[row, 0], s0.y[row, 0]]), float(s0.heading[row, 0]), p.heading_lookahead
            )
            if found is None:
                self._lateral[row] = None
                continue
            lane, s, nearest, heading = found
            self._lateral[row] = float(np.hypot(s0.x[row, 0] - nearest[0], s0.y[row, 0] - nearest[1]))
            if self._lateral[row] > p.snap_threshold:
                continue
            box = _box(nearest[0], nearest[1], heading, t.length[row], t.width[row])
            if any(box.intersects(other) for other in occupied):
                continue
            occupied.append(box)
            limit = self.scenario.roadmap.lanes[lane].speed_limit
            target = limit if limit > 0 else target  # the running value leaks to the next agent (Q4)
            self.agents.append(
                _Agent(
                    row,
                    lane,
                    _Path.of_baseline(self.scenario.roadmap.lanes[lane].centerline),
                    s,
                    float(np.hypot(s0.vx[row, 0], s0.vy[row, 0])),
                    target,
                    float(t.length[row]),
                    float(t.width[row]),
                    box,
                )
            )

    # -- stepping (section 2) ------------------------------------------------------------------

    def tick(self, ego_state: np.ndarray) -> Tracks:
        """Advance 0.1 s with the ego (rear-axle state, 11 floats) at ``ego_state`` now."""
        ego = np.asarray(ego_state, dtype=np.float64)
        ego_box = _box(ego[0], ego[1], ego[2], EGO.length, EGO.width)  # centred on the rear axle (Q8)
        self.agents = [a for a in self.agents if self._distance_to(a, ego) <= self.params.radius]
        for agent in self.agents:
            self._update(agent, ego, ego_box)
        self._k += 1
        self.step_index += 1
        self.state = self._frame()
        return self.state

    def _distance_to(self, agent: _Agent, ego: np.ndarray) -> float:
        x, y, _ = agent.path.pose(agent.progress)
        return float(np.hypot(x - ego[0], y - ego[1]))

    def _update(self, agent: _Agent, ego: np.ndarray, ego_box: shapely.Polygon) -> None:
        p = self.params
        lane = self.scenario.roadmap.lanes[agent.lane]
        if lane.speed_limit > 0:
            agent.target = lane.speed_limit
        heading = agent.path.pose(agent.progress)[2]
        corridor = agent.path.line(agent.progress, agent.path.end).buffer(agent.width / 2, cap_style="flat")
        others = [(None, ego_box)] + [(o, o.geometry) for o in self.agents if o is not agent]
        leaders = [(o, g) for o, g in others if g.intersects(corridor)]
        if not leaders:
            gap, lead_speed = agent.path.end - agent.progress - agent.length / 2, 0.0
        else:
            distances = [agent.geometry.distance(g) for _, g in leaders]
            leader, _ = leaders[int(np.argmin(distances))]
            gap = float(min(distances))
            if leader is None:
                ego_speed = float(np.hypot(ego[3], ego[4]))  # a magnitude, even reversing (Q6)
                lead_speed = ego_speed * np.cos(float(wrap_angle(ego[2] - heading)))
            else:
                lead_heading = leader.path.pose(leader.progress)[2]
                lead_speed = leader.speed * np.cos(float(wrap_angle(lead_heading - heading)))
        v = agent.speed
        s_star = p.min_gap + v * p.headway + v * (v - lead_speed) / (2.0 * np.sqrt(p.accel_max * p.decel_max))
        s_alpha = max(gap, p.min_gap)
        accel = p.accel_max * (1.0 - (v / agent.target) ** p.exponent - (s_star / s_alpha) ** 2)
        accel = float(np.clip(accel, -p.decel_max, p.accel_max))
        agent.progress += SIM_DT * v  # the old speed moves the agent
        agent.speed = max(0.0, v + SIM_DT * accel)
        agent.geometry = self._footprint(agent)

    def _footprint(self, agent: _Agent) -> shapely.Geometry:
        """Its box at the new pose, stretched forward along the lane by speed x headway (Q3, Q5)."""
        x, y, heading = agent.path.pose(agent.progress)
        box = _box(x, y, heading, agent.length, agent.width)
        ahead = agent.progress + agent.length / 2 + agent.speed * self.params.headway
        stretch = agent.path.line(agent.progress - agent.length / 2, ahead).buffer(agent.width / 2, cap_style="flat")
        return box.union(stretch)

    # -- output (sections 2.6 and 4) -------------------------------------------------------------

    def _frame(self) -> Tracks:
        t = self.scenario.tracks
        # Everything but vehicles replays the log, unseen by the IDM (Q12).
        frame = t.at(self.step_index)
        states = {name: getattr(frame, name)[:, 0].copy() for name in ("x", "y", "heading", "vx", "vy", "valid")}
        vehicles = t.agent_type == AgentType.VEHICLE
        for values in states.values():
            values[vehicles] = 0
        boxes = []
        for agent in self.agents:
            ax, ay, ah = agent.path.pose(agent.progress)
            row = agent.row
            states["x"][row], states["y"][row], states["heading"][row] = ax, ay, ah
            states["vx"][row], states["vy"][row] = agent.speed * np.cos(ah), agent.speed * np.sin(ah)
            states["valid"][row] = True
            boxes.append(_box(ax, ay, ah, agent.length, agent.width))
        active = {a.row for a in self.agents}
        for row in self._vehicles():
            if row not in active and self._parked(row) and not any(b.intersects(self._t0_box(row)) for b in boxes):
                for name in ("x", "y", "heading", "vx", "vy", "valid"):
                    states[name][row] = getattr(self.initial, name)[row, 0]
        return dataclasses.replace(frame, **{name: values[:, None] for name, values in states.items()})

    def _t0_box(self, row: int) -> shapely.Polygon:
        if row not in self._t0_boxes:
            t, s0 = self.scenario.tracks, self.initial
            self._t0_boxes[row] = _box(s0.x[row, 0], s0.y[row, 0], s0.heading[row, 0], t.length[row], t.width[row])
        return self._t0_boxes[row]

    def _parked(self, row: int) -> bool:
        """Section 2.6: a stationary vehicle off lanes and junctions, or one too far from its lane to snap."""
        s0 = self.initial
        if self._lateral[row] is None:
            point = shapely.Point(s0.x[row, 0], s0.y[row, 0])
            stationary = np.hypot(s0.vx[row, 0], s0.vy[row, 0]) < self.params.parked_speed
            return bool(
                stationary and not self._segments.containing(point, False) and not self._segments.in_intersection(point)
            )
        return self._lateral[row] > self.params.snap_threshold


def _true_ego_box(ego_state: np.ndarray) -> shapely.Polygon:
    c = EGO.rear_axle_to_center
    cx, cy = ego_state[0] + c * np.cos(ego_state[2]), ego_state[1] + c * np.sin(ego_state[2])
    return _box(cx, cy, ego_state[2], EGO.length, EGO.width)


def navsim_idm_rollout(
    scenario: Scenario,
    start: int,
    ego_states: np.ndarray,
    extra_frames: int = 9,
    params: NavsimIdmParameters = DEFAULT_NAVSIM_IDM,
) -> Tracks:
    """Frames 0 .. len(ego_states) - 1 of NAVSIM's reactive traffic reacting to ``ego_states``.

    Frame 0 is the raw log at ``start`` (nothing filtered, Q9); frame k comes from the ego at
    k - 1. Frames past the ego trajectory (``extra_frames``, for v1's TTC, which NAVSIM never
    ran with reactive traffic) extrapolate the last frame at constant velocity.
    """
    traffic = NavsimIdmTraffic(scenario, start, ego_states[0], params=params)
    frames = [traffic.state]
    for state in ego_states[:-1]:
        frames.append(traffic.tick(state))
    return Tracks.concat(frames + extrapolated(frames[-1], extra_frames))
