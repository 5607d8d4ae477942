"""Put a log's ego, tracks and lights on the evaluator's 10 Hz clock.

The rules (``docs/design-notes.md``, "Real logs"):

- **Ego**: x, y and the unwrapped heading interpolated linearly at every 0.1 s step (NAVSIM
  interpolates its 2 Hz poses the same way). Velocities and accelerations in the ego frame come
  from the log where it has them (interpolated likewise), else from central differences of the
  10 Hz poses (accelerations: of the log's velocities where it has those), each difference a
  Savitzky-Golay fit over 1.1 s (a log's jitter would otherwise read as jerk); yaw rate and yaw
  acceleration from the heading; the steering angle from the yaw rate through the kinematic
  bicycle of NAVSIM's vehicle, 0 below 0.5 m/s.
- **Tracks**: NAVSIM's rule for its 2 Hz detections (``_interpolate_gt_observation``): centre x, y,
  unwrapped heading and velocity interpolated linearly between consecutive observations of the
  same track, and only between its first and last one. Gaps longer than ``MAX_GAP`` are not
  bridged (the track is invalid in between). A track seen once is valid for the steps within half
  a source period of its observation. Missing velocities come from central differences of the
  resampled centres; static objects carry none.
- **Lights**: each step holds the latest state observed at most ``LIGHT_HOLD`` s before it
  (NAVSIM holds a 2 Hz state for five steps), else UNKNOWN.
"""

from __future__ import annotations

import numpy as np

from scenarios.geometry import wrap_angle
from scenarios.importers.source import SourceEgo, SourceLights, SourceTracks
from scenarios.savgol import savgol
from scenarios.types import EGO, SIM_DT, STATE_DIM, AgentType, LightState
from scenarios.types import StateIndex as S

MAX_GAP = 1.5  # s: longer gaps between two observations of a track are not interpolated
LIGHT_HOLD = 1.0  # s: a light state is held this long after it was last observed
STEER_SPEED = 0.5  # m/s: below it the steering angle is 0 (yaw rate / speed is meaningless)
SMOOTH_WINDOW, SMOOTH_ORDER = 11, 2  # Savitzky-Golay fit of derived rates: 1.1 s, quadratic
DECIMALS = 6  # stored floats are rounded like generated logs (1e-6 m, rad, m/s)


def grid(start: float, stop: float) -> np.ndarray:
    """(K,) times from ``start`` every 0.1 s up to ``stop`` (inclusive within 1 ms)."""
    count = int(np.floor((stop - start) / SIM_DT + 1e-3)) + 1
    return start + SIM_DT * np.arange(max(count, 0))


def _interp(times: np.ndarray, source_time: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.interp(times, source_time, values)


def ego_states(ego: SourceEgo, times: np.ndarray) -> np.ndarray:
    """(K, 11) NAVSIM ego states at ``times`` (which must lie within the ego's time span)."""
    x = _interp(times, ego.time, ego.pose[:, 0])
    y = _interp(times, ego.time, ego.pose[:, 1])
    heading = _interp(times, ego.time, np.unwrap(ego.pose[:, 2]))
    states = np.zeros((len(times), STATE_DIM))
    states[:, S.X], states[:, S.Y], states[:, S.HEADING] = x, y, heading
    if ego.velocity is not None:
        states[:, S.VX] = _interp(times, ego.time, ego.velocity[:, 0])
        states[:, S.VY] = _interp(times, ego.time, ego.velocity[:, 1])
        world_velocity = _to_world_frame(states[:, S.VX], states[:, S.VY], heading)
    else:
        world_velocity = _derivative(np.column_stack([x, y]))
        states[:, S.VX], states[:, S.VY] = _to_ego_frame(world_velocity, heading)
    if ego.acceleration is not None:
        states[:, S.AX] = _interp(times, ego.time, ego.acceleration[:, 0])
        states[:, S.AY] = _interp(times, ego.time, ego.acceleration[:, 1])
    else:
        states[:, S.AX], states[:, S.AY] = _to_ego_frame(_derivative(world_velocity), heading)
    yaw_rate = _derivative(heading[:, None])[:, 0]
    states[:, S.YAW_RATE] = yaw_rate
    states[:, S.YAW_ACC] = _derivative(yaw_rate[:, None])[:, 0]
    speed = states[:, S.VX]
    steering = np.where(speed > STEER_SPEED, np.arctan(EGO.wheel_base * yaw_rate / np.maximum(speed, 1e-6)), 0.0)
    states[:, S.STEERING] = steering
    states[:, S.STEERING_RATE] = _derivative(steering[:, None])[:, 0]
    states = np.round(states, DECIMALS)
    states[:, S.HEADING] = wrap_angle(states[:, S.HEADING])
    return states + 0.0  # no negative zeros


def _derivative(values: np.ndarray) -> np.ndarray:
    """Time derivative along axis 0 of (K, D) samples 0.1 s apart, Savitzky-Golay smoothed.

    A real log's positions carry centimetre noise and timing jitter, which plain differences
    turn into accelerations of several m/s^2 flipping sign every step (nuScenes' 2 Hz keyframes
    through ScenarioNet show a 0.5 s ripple); a 1.1 s quadratic fit keeps a car's real
    accelerations and drops that. Short logs fall back to central differences.
    """
    if len(values) < 2:
        return np.zeros_like(values)
    if len(values) < SMOOTH_WINDOW:
        return np.gradient(values, SIM_DT, axis=0)
    return savgol(values, SMOOTH_WINDOW, SMOOTH_ORDER, deriv=1, delta=SIM_DT, axis=0)


def _to_world_frame(vx: np.ndarray, vy: np.ndarray, heading: np.ndarray) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    return np.column_stack([vx * c - vy * s, vx * s + vy * c])


def _to_ego_frame(world: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(heading), np.sin(heading)
    return world[:, 0] * c + world[:, 1] * s, -world[:, 0] * s + world[:, 1] * c


def track_states(tracks: SourceTracks, times: np.ndarray) -> dict[str, np.ndarray]:
    """x, y, heading, vx, vy (N, K) float64 and valid (N, K) bool of every track at ``times``."""
    n, k = len(tracks.ids), len(times)
    out = {name: np.zeros((n, k)) for name in ("x", "y", "heading", "vx", "vy")}
    out["valid"] = np.zeros((n, k), dtype=bool)
    period = float(np.median(np.diff(tracks.time))) if len(tracks.time) > 1 else SIM_DT
    for row in range(n):
        _resample_track(tracks, row, times, period, out)
        if tracks.agent_type[row] == AgentType.STATIC:
            out["vx"][row] = 0.0
            out["vy"][row] = 0.0
    for name in ("x", "y", "heading", "vx", "vy"):
        out[name] = np.where(out["valid"], np.round(out[name], DECIMALS), 0.0) + 0.0
    out["heading"] = np.where(out["valid"], wrap_angle(out["heading"]), 0.0) + 0.0
    return out


def _resample_track(tracks: SourceTracks, row: int, times: np.ndarray, period: float, out: dict) -> None:
    seen = np.flatnonzero(tracks.valid[row])
    if seen.size == 0:
        return
    t_seen = tracks.time[seen]
    if seen.size == 1:
        valid = np.abs(times - t_seen[0]) <= period / 2.0 + 1e-6
    else:
        valid = (times >= t_seen[0] - 1e-6) & (times <= t_seen[-1] + 1e-6)
        after = np.clip(np.searchsorted(t_seen, times), 1, len(t_seen) - 1)
        bridged = (t_seen[after] - t_seen[after - 1]) <= MAX_GAP + 1e-6
        observed = np.abs(times - t_seen[np.argmin(np.abs(times[:, None] - t_seen[None]), axis=1)]) <= 1e-6
        valid &= bridged | observed
    if not valid.any():
        return
    at = times[valid]
    heading = np.unwrap(tracks.heading[row, seen])
    for name, values in (("x", tracks.x[row, seen]), ("y", tracks.y[row, seen]), ("heading", heading)):
        out[name][row, valid] = np.interp(at, t_seen, values)
    out["valid"][row] = valid
    given = np.isfinite(tracks.vx[row, seen]) & np.isfinite(tracks.vy[row, seen])
    if given.all():
        out["vx"][row, valid] = np.interp(at, t_seen, tracks.vx[row, seen])
        out["vy"][row, valid] = np.interp(at, t_seen, tracks.vy[row, seen])
    else:
        out["vx"][row], out["vy"][row] = _run_velocities(out["x"][row], out["y"][row], valid)


def _run_velocities(x: np.ndarray, y: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World velocities from positions, by central differences within each run of valid steps."""
    vx, vy = np.zeros_like(x), np.zeros_like(y)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], valid.astype(np.int8), [0]])))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        if stop - start >= 2:
            vx[start:stop] = np.gradient(x[start:stop], SIM_DT)
            vy[start:stop] = np.gradient(y[start:stop], SIM_DT)
    return vx, vy


def light_states(lights: SourceLights, times: np.ndarray) -> np.ndarray:
    """(L, K) int8 states at ``times``: the latest observation within ``LIGHT_HOLD`` s before each."""
    states = np.full((len(lights.lane_ids), len(times)), LightState.UNKNOWN, dtype=np.int8)
    if len(lights.time) == 0:
        return states
    latest = np.searchsorted(lights.time, times + 1e-6, side="right") - 1
    held = (latest >= 0) & (times - lights.time[np.maximum(latest, 0)] <= LIGHT_HOLD + 1e-6)
    states[:, held] = lights.states[:, latest[held]]
    return states
