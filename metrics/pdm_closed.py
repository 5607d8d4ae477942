"""PDM-Closed, NAVSIM's reference planner, used to normalise EP (NAVSIM_SCORING.md 3.5).

Fifteen proposals (three lateral offsets of the route centreline x five IDM target speeds)
are rolled out along their paths against a constant-velocity forecast of the agents and red
lights, tracked by the LQR on the bicycle, scored by the same scorer, and the best one kept.
It lives in ``metrics`` because EP needs it; ``agents.pdm_closed`` wraps it as an agent.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from metrics.aggregate import epdms
from metrics.scorer import V2_METRICS, score_proposals
from metrics.world import FRAMES_V2, ScoringWorld, constant_velocity_frames
from scenarios.kinematics import simulate_reference, tracking_start_state
from scenarios.types import EGO, SIM_DT

LATERAL_OFFSETS = (-1.0, 0.0, 1.0)
SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
FALLBACK_SPEED = 15.0  # m/s when no lane speed limit is known


@dataclasses.dataclass(frozen=True)
class IdmConfig:
    """PDM-Closed's IDM (NAVSIM_SCORING.md 3.5)."""

    min_gap: float = 1.0
    headway: float = 1.5
    accel_max: float = 1.5
    decel_max: float = 3.0
    exponent: float = 4.0


@dataclasses.dataclass(frozen=True)
class PdmResult:
    """PDM-Closed's choice.

    Attributes:
        poses: (41, 3) chosen proposal's reference poses at 0.1 s (t = 0 .. 4 s).
        states: (41, 11) the chosen proposal tracked by the LQR.
        proposal_poses: (15, 41, 3) every proposal.
        scores: (15,) internal scores (EPDMS without EC against the forecast).
        best: Index of the chosen proposal.
    """

    poses: np.ndarray
    states: np.ndarray
    proposal_poses: np.ndarray
    scores: np.ndarray
    best: int


def _resample(line: np.ndarray, spacing: float = 0.5) -> np.ndarray:
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.arange(0.0, s[-1] + 1e-9, spacing)
    return np.stack([np.interp(q, s, line[:, 0]), np.interp(q, s, line[:, 1])], axis=1)


def offset_paths(centerline: np.ndarray, start_s: float, offsets=LATERAL_OFFSETS) -> tuple[np.ndarray, np.ndarray]:
    """Paths parallel to the centreline from ``start_s - 5`` m to ``start_s + 200`` m.

    Returns:
        ((O, N, 3) poses along each offset path, (N,) arc length along the centreline).
    """
    pts = _resample(centerline)
    s = np.arange(len(pts)) * 0.5
    keep = (s >= start_s - 5.0) & (s <= start_s + 200.0)  # 4 s never covers more
    pts, s = pts[keep], s[keep]
    if len(pts) < 2:
        pts = np.vstack([pts, pts[-1:] + 0.1]) if len(pts) else np.array([[0.0, 0.0], [0.1, 0.0]])
        s = np.array([start_s, start_s + 0.1])
    d = np.gradient(pts, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    paths = np.stack([np.column_stack([pts + o * normal, heading]) for o in offsets])
    return paths, s


def _obstacles_along(
    paths: np.ndarray, path_s: np.ndarray, world: ScoringWorld, frames
) -> tuple[np.ndarray, np.ndarray]:
    """Per offset path and forecast frame: (nearest obstacle's rear arc length, its speed along the path).

    Obstacles are forecast agent boxes in the path corridor and red on-route connectors.
    """
    n_off, num_frames = paths.shape[0], FRAMES_V2
    rear = np.full((n_off, num_frames), np.inf)
    speed = np.zeros((n_off, num_frames))
    heading = paths[..., 2]
    for o in range(n_off):
        pts = paths[o, :, :2]
        for a in range(frames.num_agents):
            centers = np.stack([frames.x[a, :num_frames], frames.y[a, :num_frames]], axis=1)  # (F, 2)
            d2 = ((centers[:, None, :] - pts[None]) ** 2).sum(-1)
            idx = np.argmin(d2, axis=1)
            rel = frames.heading[a, :num_frames] - heading[o, idx]
            across = np.abs(np.sin(rel)) * frames.length[a] / 2 + np.abs(np.cos(rel)) * frames.width[a] / 2
            along = np.abs(np.cos(rel)) * frames.length[a] / 2 + np.abs(np.sin(rel)) * frames.width[a] / 2
            inside = np.sqrt(d2[np.arange(num_frames), idx]) < EGO.width / 2 + across + 0.2
            s_rear = path_s[idx] - along
            v_along = frames.vx[a, :num_frames] * np.cos(heading[o, idx]) + frames.vy[a, :num_frames] * np.sin(
                heading[o, idx]
            )
            better = inside & (s_rear < rear[o])
            rear[o] = np.where(better, s_rear, rear[o])
            speed[o] = np.where(better, v_along, speed[o])
        line = shapely.LineString(pts)
        for k, poly in enumerate(world.layers.signalled):
            if world.red[0, k] and line.intersects(poly):
                entry = path_s[0] + line.project(shapely.Point(line.intersection(poly).coords[0]))
                rear[o] = np.minimum(rear[o], entry)
    return rear, speed


def idm_rollout(
    start_s: float,
    speed: float,
    targets: np.ndarray,
    rear: np.ndarray,
    lead_speed: np.ndarray,
    path_end: float,
    config: IdmConfig = IdmConfig(),
) -> np.ndarray:
    """IDM along a path for each target speed: (V, 41) arc lengths of the rear axle.

    Args:
        targets: (V,) target speeds.
        rear: (41,) nearest obstacle's rear arc length per frame (inf if none).
        lead_speed: (41,) its speed along the path.
        path_end: Arc length where the path ends (treated as a stopped obstacle).
    """
    v = np.full(len(targets), max(speed, 0.0))
    s = np.full(len(targets), start_s)
    out = np.zeros((len(targets), FRAMES_V2))
    out[:, 0] = s
    for k in range(FRAMES_V2 - 1):
        front = s + EGO.front_length
        obstacle = min(rear[k], path_end)
        gap = np.maximum(obstacle - front, 0.01)
        closing = v - (lead_speed[k] if rear[k] < path_end else 0.0)
        desired = (
            config.min_gap + v * config.headway + v * closing / (2.0 * np.sqrt(config.accel_max * config.decel_max))
        )
        free = 1.0 - (v / np.maximum(targets, 0.1)) ** config.exponent
        interaction = (np.maximum(desired, 0.0) / gap) ** 2 if np.isfinite(obstacle) else 0.0
        accel = np.clip(config.accel_max * (free - interaction), -config.decel_max, config.accel_max)
        v = np.maximum(v + accel * SIM_DT, 0.0)
        s = s + v * SIM_DT
        out[:, k + 1] = s
    return out


def _poses_at(path: np.ndarray, path_s: np.ndarray, s: np.ndarray) -> np.ndarray:
    x = np.interp(s, path_s, path[:, 0])
    y = np.interp(s, path_s, path[:, 1])
    h = np.interp(s, path_s, np.unwrap(path[:, 2]))
    return np.stack([x, y, h], axis=-1)


def speed_limit_at(world: ScoringWorld, roadmap) -> float:
    """Speed limit of the lane holding the ego's rear axle (fallback 15 m/s)."""
    point = shapely.Point(world.start_state[:2])
    hits = world.layers.lane_tree.query(point, predicate="within")
    limits = [roadmap.lanes[i].speed_limit for i in hits]
    return float(max(limits)) if limits else FALLBACK_SPEED


def pdm_closed(world: ScoringWorld, roadmap) -> PdmResult:
    """Run PDM-Closed from the world's start state."""
    start = tracking_start_state(world.start_state)
    centerline = np.asarray(world.layers.centerline.coords)
    line = world.layers.centerline
    start_s = line.project(shapely.Point(start[:2]))
    paths, path_s = offset_paths(centerline, start_s)
    forecast = constant_velocity_frames(world.frames, FRAMES_V2)
    rear, lead_speed = _obstacles_along(paths, path_s, world, forecast)
    targets = speed_limit_at(world, roadmap) * np.array(SPEED_FRACTIONS)
    proposals = []
    for o in range(paths.shape[0]):
        s = idm_rollout(start_s, float(start[3]), targets, rear[o], lead_speed[o], path_s[-1] - 1.0)
        poses = _poses_at(paths[o], path_s, s)
        poses[:, 0] = start[:3]  # every proposal starts at the true pose
        proposals.append(poses)
    proposal_poses = np.concatenate(proposals)
    proposal_poses[..., 2] = np.angle(np.exp(1j * proposal_poses[..., 2]))
    states = simulate_reference(proposal_poses, start)
    internal = dataclasses.replace(world, frames=forecast)
    results, _ = score_proposals(states, internal, V2_METRICS)
    scores = epdms({name: results[name].value for name in V2_METRICS} | {"ec": None})
    best = int(np.argmax(scores))
    return PdmResult(proposal_poses[best], states[best], proposal_poses, scores, best)
