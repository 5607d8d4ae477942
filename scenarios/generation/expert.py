"""The expert ego: a careful driver on NAVSIM's kinematic bicycle.

Longitudinal control is IDM against the tightest of: the nearest object in its path corridor,
a red (or stoppable yellow) light, traffic with right of way at the next conflict, the end of a
dead-end lane, and speed limits and curvature ahead. Lateral control is curvature feed-forward
from the reference path plus critically damped feedback on the lateral and heading errors;
lane changes blend the path into the neighbouring lane.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenarios.geometry import wrap_angle
from scenarios.hwenv import IdmParameters, RoadUser, TrafficControl, idm_free_accel, idm_gap_accel
from scenarios.kinematics import bicycle_step
from scenarios.paths import PATH_SPACING, ReferencePath, arc_length
from scenarios.roadmap import RoadMap
from scenarios.types import EGO
from scenarios.types import StateIndex as S


def blended_path(old: ReferencePath, new: ReferencePath, s_start: float, length: float) -> ReferencePath:
    """A lane change: follow ``old`` to ``s_start``, then ease onto ``new`` over ``length`` m."""
    keep = old.s <= s_start
    q = np.arange(s_start, s_start + length, PATH_SPACING)
    blended, labels = [], []
    for si in q:
        p_old = old.point_at(si)
        s_new, _ = new.project(p_old)
        p_new = new.point_at(s_new)
        u = (si - s_start) / length
        w = u * u * u * (10 - 15 * u + 6 * u * u)  # quintic smoothstep: zero slope and curvature at both ends
        blended.append((1 - w) * p_old + w * p_new)
        labels.append(new.lane_at(s_new) if w > 0.5 else old.lane_at(si))
    end_s, _ = new.project(old.point_at(s_start + length))
    tail = new.s > end_s + PATH_SPACING
    points = np.concatenate([old.points[keep], np.array(blended), new.points[tail]])
    lane_ids = (
        [lid for lid, k in zip(old.lane_ids, keep, strict=True) if k]
        + labels
        + [lid for lid, k in zip(new.lane_ids, tail, strict=True) if k]
    )
    return ReferencePath(points, arc_length(points), lane_ids, new.dead_end)


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Driving style of the expert.

    Attributes:
        idm: Car-following parameters (target speed is the desired cruise speed).
        lateral_accel: Comfortable lateral acceleration for curve speeds in m/s^2.
        max_decel: Hardest braking the expert ever commands (positive) in m/s^2.
        yellow_decel: Deceleration up to which it stops for a yellow light in m/s^2.
        gap_margin: Time gap it leaves traffic with right of way in s.
        maneuver_accel: Acceleration it uses to get through a junction in m/s^2.
        corridor_margin: Extra half-width of its path corridor in m.
    """

    idm: IdmParameters
    lateral_accel: float = 2.0
    max_decel: float = 8.0
    yellow_decel: float = 5.0
    gap_margin: float = 1.2
    maneuver_accel: float = 2.0
    corridor_margin: float = 0.35


@dataclasses.dataclass
class Obstacle:
    """Another road user as the expert perceives it (centre pose, world velocity, box)."""

    x: float
    y: float
    heading: float
    vx: float
    vy: float
    length: float
    width: float


class Expert:
    """The expert ego driver.

    Args:
        roadmap: The scene's map.
        control: Shared lights and right of way.
        path: The reference path to follow.
        state: (11,) initial rear-axle state.
        config: Driving style.
    """

    def __init__(
        self, roadmap: RoadMap, control: TrafficControl, path: ReferencePath, state: np.ndarray, config: ExpertConfig
    ) -> None:
        self.roadmap = roadmap
        self.control = control
        self.path = path
        self.state = np.asarray(state, dtype=np.float64).copy()
        self.config = config
        self.decisions: dict = {}
        self.lane_change_target: ReferencePath | None = None
        self.lane_changes = 0

    @property
    def center(self) -> np.ndarray:
        """Box centre in m."""
        c = EGO.rear_axle_to_center
        return self.state[:2] + c * np.array([np.cos(self.state[S.HEADING]), np.sin(self.state[S.HEADING])])

    @property
    def speed(self) -> float:
        """Speed in m/s."""
        return float(self.state[S.VX])

    def progress(self) -> float:
        """Arc length of the rear axle along the path."""
        return self.path.project(self.state[:2])[0]

    def request_lane_change(self, target: ReferencePath) -> None:
        """Change onto ``target`` as soon as it is safe."""
        self.lane_change_target = target

    def act(self, obstacles: list[Obstacle], users: list[RoadUser]) -> tuple[float, float]:
        """Commands (acceleration, steering rate) for this tick."""
        s = self.progress()
        if self.lane_change_target is not None and self._lane_change_safe(obstacles):
            length = float(np.clip(self.speed * 4.0, 30.0, 90.0))
            self.path = blended_path(self.path, self.lane_change_target, s + 1.0, length)
            self.lane_change_target = None
            self.lane_changes += 1
            s = self.progress()
        accel = self._longitudinal(s, obstacles, users)
        return accel, self._steering_rate(s)

    def step(self, accel: float, steering_rate: float) -> None:
        """Advance the bicycle one tick; the speed never goes negative."""
        nxt = bicycle_step(self.state, np.float64(accel), np.float64(steering_rate))
        if nxt[S.VX] < 0.0:
            nxt[S.VX] = 0.0
        self.state = nxt

    # -- lateral --------------------------------------------------------------------------

    def _steering_rate(self, s: float) -> float:
        """Curvature feed-forward from the path plus lateral and heading feedback.

        With curvature command ``k = k_path - (w / v)^2 e - 2 z w / v * psi`` the rear axle's
        lateral error obeys ``e'' + 2 z w e' + w^2 e = 0``: critically damped tracking at any speed.
        """
        v = max(self.speed, 2.0)
        _, lateral = self.path.project(self.state[:2])
        i = int(np.clip(np.searchsorted(self.path.s, s), 0, len(self.path.s) - 1))
        heading_error = float(wrap_angle(self.state[S.HEADING] - self.path.headings[i]))
        preview = (self.path.s > s) & (self.path.s <= s + max(0.3 * v, 1.0))
        k_path = float(np.mean(self.path.curvature[preview])) if np.any(preview) else 0.0
        omega, zeta = 0.9, 0.95
        curvature = k_path - (omega / v) ** 2 * lateral - 2.0 * zeta * omega / v * heading_error
        steering = float(np.arctan(curvature * EGO.wheel_base))
        # The lagged actuator moves ~2/3 of a step's command; ask for the whole error each tick.
        return float(np.clip((steering - self.state[S.STEERING]) / 0.1, -1.2, 1.2))

    # -- longitudinal ---------------------------------------------------------------------

    def _longitudinal(self, s: float, obstacles: list[Obstacle], users: list[RoadUser]) -> float:
        idm = self.config.idm
        v = self.speed
        front = s + EGO.front_length
        target = self._target_speed(s)
        accel = idm_free_accel(v, target, idm.comfort_acc, idm.delta)
        lead = self._leader(s, obstacles)
        if lead is not None:
            gap, lead_speed = lead
            accel = min(accel, idm_gap_accel(v, target, gap, v - lead_speed, idm))
        stop_at = self._stop_point(front, users)
        if stop_at is not None:
            accel = min(accel, idm_gap_accel(v, target, max(stop_at - front, 0.05), v, idm))
        if v < 0.05 and accel < 0:
            return 0.0
        return float(np.clip(accel, -self.config.max_decel, idm.comfort_acc))

    def _target_speed(self, s: float) -> float:
        ahead = (self.path.s >= s) & (self.path.s <= s + 120.0)
        if not np.any(ahead):
            return self.config.idm.target_speed
        limits = np.array(
            [self.roadmap.lane(lid).speed_limit for lid in np.asarray(self.path.lane_ids, dtype=object)[ahead]]
        )
        curve = np.sqrt(self.config.lateral_accel / np.maximum(np.abs(self.path.curvature[ahead]), 1e-4))
        allowed = np.minimum(limits, curve)
        distance = np.maximum(self.path.s[ahead] - s - EGO.front_length, 0.0)
        reachable = np.sqrt(allowed**2 + 2.0 * 1.2 * distance)
        return float(min(self.config.idm.target_speed, reachable.min()))

    def _leader(self, s: float, obstacles: list[Obstacle]) -> tuple[float, float] | None:
        """(bumper gap, speed along the path) of the nearest object in the path corridor.

        An object counts if it is in the corridor now or will be in 1 s at constant velocity,
        so a vehicle cutting in is seen while it is still changing lanes.
        """
        if not obstacles:
            return None
        window = (self.path.s >= s) & (self.path.s <= s + 100.0)
        pts, ss, hs = self.path.points[window], self.path.s[window], self.path.headings[window]
        if len(pts) == 0:
            return None
        best = None
        for horizon in (0.0, 1.0):
            centers = np.array([[o.x + horizon * o.vx, o.y + horizon * o.vy] for o in obstacles])
            d2 = np.sum((centers[:, None, :] - pts[None]) ** 2, axis=2)
            nearest = np.argmin(d2, axis=1)
            for k, o in enumerate(obstacles):
                i = nearest[k]
                rel = o.heading - hs[i]
                across = abs(np.sin(rel)) * o.length / 2 + abs(np.cos(rel)) * o.width / 2
                along = abs(np.cos(rel)) * o.length / 2 + abs(np.sin(rel)) * o.width / 2
                if np.sqrt(d2[k, i]) > EGO.width / 2 + across + self.config.corridor_margin:
                    continue
                if ss[i] <= s + EGO.rear_axle_to_center + horizon * self.speed:  # its centre is behind ours
                    continue
                speed_along = o.vx * np.cos(hs[i]) + o.vy * np.sin(hs[i])
                gap = ss[i] - horizon * speed_along - (s + EGO.front_length) - along
                if best is None or gap < best[0]:
                    best = (gap, speed_along)
        return best

    def _stop_point(self, front: float, users: list[RoadUser]) -> float | None:
        """Path arc length the front bumper must stop before, if any."""
        stops = []
        v = self.speed
        for lane_id, start, end in self.path.lane_spans():
            if end < front - 1.0 or start > front + 120.0:
                continue
            line = self.control.stop_lines.get(lane_id)
            if line is not None and front < start + line.s + 0.5:
                gap = start + line.s - 1.0 - front
                if self.control.must_stop_at(line, self.decisions, gap, v, self.config.yellow_decel):
                    stops.append(start + line.s - 1.0)
            approaching = lane_id in self.control.conflicts and front < start - TrafficControl.COMMIT_DISTANCE
            if approaching and self.control.blocked(
                lane_id, start - front, v, users, self, self.config.maneuver_accel, self.config.gap_margin
            ):
                stops.append(start - 1.0)
        if self.path.dead_end:
            to_end = self.path.s[-1] - 3.0 - front
            # Brake for the end of a dead-end lane only when a comfortable stop needs it.
            if v * v / (2.0 * max(to_end, 0.5)) > 1.5:
                stops.append(self.path.s[-1] - 3.0)
        return min(stops) if stops else None

    # -- lane changes ---------------------------------------------------------------------

    def _lane_change_safe(self, obstacles: list[Obstacle]) -> bool:
        """MOBIL's safety test against the target lane's leader and follower."""
        target = self.lane_change_target
        s_t, _ = target.project(self.center)
        v = self.speed
        idm = self.config.idm
        for o in obstacles:
            s_o, lat = target.project(np.array([o.x, o.y]))
            if abs(lat) > 2.5:
                continue
            speed_o = float(np.hypot(o.vx, o.vy))
            gap_ahead = s_o - s_t - (EGO.length + o.length) / 2
            gap_behind = s_t - s_o - (EGO.length + o.length) / 2
            if -5.0 < s_o - s_t < 0.0 or 0.0 <= s_o - s_t < 5.0:
                return False
            if s_o >= s_t and (
                gap_ahead < 6.0 or idm_gap_accel(v, idm.target_speed, gap_ahead, v - speed_o, idm) < -2.0
            ):
                return False
            if s_o < s_t and (
                gap_behind < 6.0 or idm_gap_accel(speed_o, speed_o + 2.0, gap_behind, speed_o - v, idm) < -2.0
            ):
                return False
        return True
