"""NC (no at-fault collisions) and TTC (time to collision within bound), NAVSIM_SCORING.md 3.1, 3.6.

Overlaps are found with one STRtree query over every (step, agent) box; NAVSIM's sequential
rules (an object judged not at fault is ignored afterwards) then run only on the overlaps.
"""

from __future__ import annotations

import numpy as np
import shapely

from metrics.registry import METRICS, MetricInput, MetricResult, none_found
from metrics.world import ScoringWorld, ego_corners
from scenarios.types import AgentType

STOPPED_SPEED = 0.05  # m/s, ego and track (nuplan v1.2)
AHEAD_DEG = 30.0
BEHIND_DEG = 150.0
TTC_OFFSETS = (0, 3, 6, 9)  # projection offsets in 0.1 s steps
TTC_EGO_SPEED = 0.005  # m/s

STOPPED_EGO, STOPPED_TRACK, ACTIVE_REAR, ACTIVE_FRONT, ACTIVE_LATERAL = range(5)
COLLISION_TYPES = ("stopped_ego", "stopped_track", "active_rear", "active_front", "active_lateral")


def overlaps(
    ego_corners_: np.ndarray, ego_frames: np.ndarray, ego_worlds: np.ndarray, world: ScoringWorld
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (ego box index, agent row) whose boxes intersect (touching counts) in the same frame.

    Each ego box meets only the agents of its own world. A vectorised bounding-circle test picks
    candidate pairs; shapely decides each candidate exactly, so results equal an all-pairs
    shapely test.

    Args:
        ego_corners_: (N, 4, 2) ego box corners.
        ego_frames: (N,) the agent frame each ego box is compared at.
        ego_worlds: (N,) the world of each ego box.
        world: The worlds.
    """
    frames, a = world.frames, world.agents_per_world
    n = ego_corners_.shape[0]
    if n == 0 or a == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    centers = ego_corners_.mean(axis=1)  # (N, 2)
    ego_radius = np.linalg.norm(ego_corners_[:, 0] - centers, axis=1)
    rows = ego_worlds[:, None] * a + np.arange(a)  # (N, A) agent rows of each box's world
    ax, ay = frames.x[rows, ego_frames[:, None]], frames.y[rows, ego_frames[:, None]]
    agent_radius = np.hypot(frames.length, frames.width)[rows] / 2.0
    near = (ax - centers[:, :1]) ** 2 + (ay - centers[:, 1:]) ** 2 <= (ego_radius[:, None] + agent_radius + 1e-6) ** 2
    near &= frames.valid[rows, ego_frames[:, None]]
    ego_idx, slot = np.nonzero(near)
    if ego_idx.size == 0:
        return ego_idx, slot
    agent_rows = rows[ego_idx, slot]
    agent_corners = frames.corners[agent_rows, ego_frames[ego_idx]]
    maybe = ~clearly_separated(ego_corners_[ego_idx], agent_corners)
    ego_idx, agent_rows, agent_corners = ego_idx[maybe], agent_rows[maybe], agent_corners[maybe]
    hit = shapely.intersects(shapely.polygons(ego_corners_[ego_idx]), shapely.polygons(agent_corners))
    return ego_idx[hit], agent_rows[hit]


def clearly_separated(a: np.ndarray, b: np.ndarray, margin: float = 1e-6) -> np.ndarray:
    """(N,) whether boxes a[i] and b[i] ((N, 4, 2) corners) are apart by more than ``margin``.

    A separating-axis test over the four edge normals; pairs it cannot rule out go to shapely,
    so touching and near-touching pairs are still decided exactly.
    """
    axes = np.concatenate([a[:, 1:3] - a[:, 0:2], b[:, 1:3] - b[:, 0:2]], axis=1)  # (N, 4, 2) edge directions
    normals = np.stack([-axes[..., 1], axes[..., 0]], axis=-1)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    pa = np.einsum("nkd,ncd->nkc", normals, a)  # (N, 4 axes, 4 corners)
    pb = np.einsum("nkd,ncd->nkc", normals, b)
    gap = np.maximum(pb.min(-1) - pa.max(-1), pa.min(-1) - pb.max(-1))
    return np.any(gap > margin, axis=1)


def angle_to(states: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Degrees between the ego heading and the vector from its rear axle to ``points`` (NaN if equal)."""
    vec = points - states[..., :2]
    norm = np.linalg.norm(vec, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = (np.cos(states[..., 2]) * vec[..., 0] + np.sin(states[..., 2]) * vec[..., 1]) / norm
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def classify(
    state: np.ndarray,
    front_bumper: shapely.LineString,
    agent_poly,
    agent_center: np.ndarray,
    is_agent: bool,
    agent_speed: float,
) -> int:
    """NAVSIM's collision type; the first matching rule wins."""
    if np.hypot(state[3], state[4]) <= STOPPED_SPEED:
        return STOPPED_EGO
    if not is_agent or agent_speed <= STOPPED_SPEED:
        return STOPPED_TRACK
    if angle_to(state, agent_center) > BEHIND_DEG:
        return ACTIVE_REAR
    if shapely.intersects(front_bumper, agent_poly):
        return ACTIVE_FRONT
    return ACTIVE_LATERAL


@METRICS.register("nc", values="ternary", description="no at-fault collision (0, 0.5 for static objects, 1)")
def no_at_fault_collision(inputs: MetricInput) -> MetricResult:
    """NC: 0 (0.5 for a static object) at the first at-fault collision, else 1."""
    states, frames, area = inputs.states, inputs.world.frames, inputs.area
    p, t = states.shape[:2]
    corners = ego_corners(states)
    worlds = np.repeat(inputs.world.worlds(p), t)
    ego_idx, agent_rows = overlaps(corners.reshape(-1, 4, 2), np.tile(np.arange(t), p), worlds, inputs.world)
    value = np.ones(p)
    first = none_found(p)
    culprit = np.full(p, -1, dtype=np.int64)
    kind = np.full(p, -1, dtype=np.int64)
    order = np.lexsort((agent_rows, ego_idx))  # by proposal, then step, then agent
    ignored: set[tuple[int, int]] = set()
    for e, a in zip(ego_idx[order], agent_rows[order], strict=True):
        pi, ti = divmod(int(e), t)
        if (pi, a) in ignored:
            continue
        bumper = shapely.LineString([corners[pi, ti, 0], corners[pi, ti, 3]])
        is_agent = frames.agent_type[a] != AgentType.STATIC
        center = np.array([frames.x[a, ti], frames.y[a, ti]])
        agent_poly = shapely.polygons(frames.corners[a, ti])
        collision = classify(states[pi, ti], bumper, agent_poly, center, is_agent, frames.initial_speed[a])
        at_fault = collision in (STOPPED_TRACK, ACTIVE_FRONT) or (
            collision == ACTIVE_LATERAL and (area.multiple_lanes[pi, ti] or area.non_drivable[pi, ti])
        )
        if not at_fault:
            ignored.add((pi, a))
            continue
        score = 0.5 if frames.agent_type[a] == AgentType.STATIC else 0.0
        if score < value[pi]:
            value[pi], first[pi], culprit[pi], kind[pi] = score, ti, frames.ids[a], collision
    return MetricResult(value, first, {"track_id": culprit, "collision_type": kind})


def _ttc(inputs: MetricInput, last_step: int) -> MetricResult:
    """TTC over ego steps 0..last_step, looking 0.3/0.6/0.9 s ahead at constant velocity."""
    states, frames, area = inputs.states, inputs.world.frames, inputs.area
    p = states.shape[0]
    steps = np.arange(last_step + 1)
    offsets = np.array(TTC_OFFSETS)
    base = states[:, steps]  # (P, S, 11)
    speed = np.hypot(base[..., 3], base[..., 4])
    shift = speed[..., None] * offsets * 0.1  # (P, S, F)
    dx, dy = shift * np.cos(base[..., 2])[..., None], shift * np.sin(base[..., 2])[..., None]
    corners = ego_corners(base)[:, :, None] + np.stack([dx, dy], axis=-1)[:, :, :, None, :]  # (P, S, F, 4, 2)
    frame_of = (steps[:, None] + offsets[None]).reshape(-1)
    worlds = np.repeat(inputs.world.worlds(p), len(frame_of))
    ego_idx, agent_rows = overlaps(corners.reshape(-1, 4, 2), np.tile(frame_of, p), worlds, inputs.world)
    value, first = np.ones(p), none_found(p)
    culprit = np.full(p, -1, dtype=np.int64)
    per_prop = len(steps) * len(offsets)
    ignored: set[tuple[int, int]] = set()
    for e, a in zip(*_sorted_pairs(ego_idx, agent_rows), strict=True):
        pi, rest = divmod(int(e), per_prop)
        si, fi = divmod(rest, len(offsets))
        if value[pi] == 0.0 or (pi, a) in ignored or speed[pi, si] < TTC_EGO_SPEED:
            continue
        frame = si + offsets[fi]
        angle = angle_to(base[pi, si], np.array([frames.x[a, frame], frames.y[a, frame]]))
        ahead, behind = angle < AHEAD_DEG, angle > BEHIND_DEG  # NaN makes both false
        risky_area = area.multiple_lanes[pi, si] or area.non_drivable[pi, si] or area.rear_axle_in_intersection[pi, si]
        if ahead or (risky_area and not behind):
            value[pi], first[pi], culprit[pi] = 0.0, si, frames.ids[a]
        else:
            ignored.add((pi, a))
    return MetricResult(value, first, {"track_id": culprit})


def _sorted_pairs(ego_idx: np.ndarray, agent_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.lexsort((agent_rows, ego_idx))  # proposal, step, offset, then agent
    return ego_idx[order], agent_rows[order]


@METRICS.register("ttc", values="binary", description="time to collision within bound (v2: steps 0..31)")
def time_to_collision(inputs: MetricInput) -> MetricResult:
    """TTC (v2): projections stay inside the 41 frames, so steps 0..31."""
    return _ttc(inputs, inputs.states.shape[1] - 1 - max(TTC_OFFSETS))


@METRICS.register(
    "ttc_v1", values="binary", description="time to collision within bound (v1: steps 0..40, 5 s of agents)"
)
def time_to_collision_v1(inputs: MetricInput) -> MetricResult:
    """TTC (v1): every step, agents observed 0.9 s past the horizon."""
    last = min(inputs.states.shape[1] - 1, inputs.world.frames.num_steps - 1 - max(TTC_OFFSETS))
    return _ttc(inputs, last)
