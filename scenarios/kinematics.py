"""Vehicle kinematics: NAVSIM's kinematic bicycle with first-order actuator lags.

The reference point is the rear axle. States use the 11-float layout of
:class:`scenarios.types.StateIndex`; every function is vectorised over leading dimensions.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenarios.geometry import wrap_angle
from scenarios.types import EGO, SIM_DT
from scenarios.types import StateIndex as S


@dataclasses.dataclass(frozen=True)
class BicycleParameters:
    """Constants of the kinematic bicycle (NAVSIM's ``batch_kinematic_bicycle``).

    Attributes:
        wheel_base: Axle distance in m.
        accel_time_constant: First-order lag of the acceleration actuator in s.
        steering_time_constant: First-order lag of the steering actuator in s.
        max_steering: Steering limit in rad.
        dt: Integration step in s.
    """

    wheel_base: float = EGO.wheel_base
    accel_time_constant: float = 0.2
    steering_time_constant: float = 0.05
    max_steering: float = np.pi / 3
    dt: float = SIM_DT


DEFAULT_BICYCLE = BicycleParameters()


def bicycle_step(
    states: np.ndarray,
    accel_cmd: np.ndarray,
    steering_rate_cmd: np.ndarray,
    params: BicycleParameters = DEFAULT_BICYCLE,
) -> np.ndarray:
    """Advance states by one step.

    The pose update uses the old speed, heading and steering (explicit Euler), exactly as
    NAVSIM; lateral velocity and acceleration of the simulated state are always 0.

    Args:
        states: (..., 11) float64 states at the rear axle.
        accel_cmd: (...) commanded longitudinal acceleration in m/s^2.
        steering_rate_cmd: (...) commanded steering rate in rad/s.
        params: Model constants.

    Returns:
        (..., 11) float64 states one step later.
    """
    dt = params.dt
    x, y, heading = states[..., S.X], states[..., S.Y], states[..., S.HEADING]
    speed, accel, steering = states[..., S.VX], states[..., S.AX], states[..., S.STEERING]
    accel_new = accel + dt / (dt + params.accel_time_constant) * (accel_cmd - accel)
    steering_ideal = steering + dt * steering_rate_cmd
    steering_lagged = steering + dt / (dt + params.steering_time_constant) * (steering_ideal - steering)
    steering_rate_new = (steering_lagged - steering) / dt

    out = np.zeros(np.broadcast_shapes(states.shape), dtype=np.float64)
    out[..., S.X] = x + speed * np.cos(heading) * dt
    out[..., S.Y] = y + speed * np.sin(heading) * dt
    out[..., S.HEADING] = wrap_angle(heading + speed * np.tan(steering) / params.wheel_base * dt)
    out[..., S.VX] = speed + accel_new * dt
    out[..., S.AX] = accel_new
    # np.minimum/np.maximum: np.clip's values without its overhead (this runs every tracked step)
    limit = params.max_steering
    out[..., S.STEERING] = np.minimum(np.maximum(steering + steering_rate_new * dt, -limit), limit)
    out[..., S.STEERING_RATE] = steering_rate_new
    out[..., S.YAW_RATE] = out[..., S.VX] * np.tan(out[..., S.STEERING]) / params.wheel_base
    out[..., S.YAW_ACC] = (out[..., S.YAW_RATE] - states[..., S.YAW_RATE]) / dt
    return out


# ---- plans to reference poses ---------------------------------------------------------------


def interpolate_plan(
    plan: np.ndarray, initial_state: np.ndarray, plan_dt: float = 0.5, num_steps: int = 40
) -> np.ndarray:
    """Reference poses at 10 Hz from plans in the ego frame, with the true initial pose in front.

    Plans are composed with the initial rear-axle pose, the initial pose is prepended at t = 0,
    and x, y and the unwrapped heading are interpolated linearly (nuPlan's
    ``InterpolatedTrajectory``), as NAVSIM's ``transform_trajectory`` does.

    Args:
        plan: (..., num_poses, 3) float64 poses (x, y, heading) in the ego frame at
            t = plan_dt, 2 plan_dt, ...
        initial_state: (..., >=3) float64 initial rear-axle pose in the world.
        plan_dt: Spacing of plan poses in s.
        num_steps: Number of 0.1 s steps of the reference (40 -> 41 poses).

    Returns:
        (..., num_steps + 1, 3) float64 world poses at t = 0, 0.1, ..., num_steps * 0.1 s.
    """
    from scenarios.geometry import to_world

    plan = np.asarray(plan, dtype=np.float64)
    origin = np.asarray(initial_state, dtype=np.float64)[..., :3]
    world = to_world(plan, origin[..., None, :])
    poses = np.concatenate([origin[..., None, :], world], axis=-2)
    times = np.arange(poses.shape[-2]) * plan_dt
    query = np.arange(num_steps + 1) * SIM_DT
    heading = np.unwrap(poses[..., 2], axis=-1)
    flat = poses.reshape(-1, poses.shape[-2], 3)
    flat_heading = heading.reshape(-1, poses.shape[-2])
    out = np.empty((flat.shape[0], num_steps + 1, 3))
    for i in range(flat.shape[0]):
        out[i, :, 0] = np.interp(query, times, flat[i, :, 0])
        out[i, :, 1] = np.interp(query, times, flat[i, :, 1])
        out[i, :, 2] = wrap_angle(np.interp(query, times, flat_heading[i]))
    return out.reshape(*poses.shape[:-2], num_steps + 1, 3)


# ---- NAVSIM's batched LQR tracker ------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LqrParameters:
    """Constants of NAVSIM's ``BatchLQRTracker`` (NAVSIM_SCORING.md section 2).

    Attributes:
        horizon: Tracking horizon in steps.
        q_longitudinal: Longitudinal state weight.
        r_longitudinal: Longitudinal input weight.
        q_lateral: Lateral state weights (lateral error, heading error, steering).
        r_lateral: Lateral input weight.
        jerk_penalty: Regularisation of the velocity fit.
        curvature_rate_penalty: Regularisation of the curvature fit.
        initial_curvature_penalty: Regularisation of the initial curvature.
        stopping_gain: Proportional gain of the stopping controller.
        stopping_velocity: Below this speed (both reference and actual) the stopping controller acts.
        velocity_fit: ``navsim`` (default) penalises the velocity fit with the matrix NAVSIM v2.2
            really builds (NAVSIM_SCORING.md section 10): mostly the accelerations themselves;
            ``corrected`` penalises their first differences (the jerk), as the fit intends.
    """

    horizon: int = 10
    q_longitudinal: float = 10.0
    r_longitudinal: float = 1.0
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)
    r_lateral: float = 1.0
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    initial_curvature_penalty: float = 1e-10
    stopping_gain: float = 0.5
    stopping_velocity: float = 0.2
    velocity_fit: str = "navsim"

    def __post_init__(self) -> None:
        if self.velocity_fit not in VELOCITY_FITS:
            raise ValueError(
                f"LqrParameters.velocity_fit: expected one of {VELOCITY_FITS}, found {self.velocity_fit!r}"
            )


VELOCITY_FITS = ("navsim", "corrected")
DEFAULT_LQR = LqrParameters()
CORRECTED_LQR = LqrParameters(velocity_fit="corrected")


def lqr_parameters(velocity_fit: str) -> LqrParameters:
    """The tracker constants with the named velocity-fit penalty (``navsim`` or ``corrected``)."""
    return DEFAULT_LQR if velocity_fit == "navsim" else LqrParameters(velocity_fit=velocity_fit)


def difference_matrix(n: int) -> np.ndarray:
    """(n - 1, n) first differences: row i is a_{i+1} - a_i."""
    return np.eye(n - 1, n, 1) - np.eye(n - 1, n)


def navsim_banded_matrix(n: int) -> np.ndarray:
    """(n - 1, n) the jerk-penalty matrix as NAVSIM v2.2 builds it.

    NAVSIM writes the +1 band and then a -1 identity over the first n - 1 columns, which erases
    the +1 of every row but the last: row i is -a_i for i < n - 2, the last row a_{n-1} - a_{n-2}.
    """
    out = np.eye(n - 1, n, 1)
    out[:, : n - 1] = -np.eye(n - 1)
    return out


def velocity_penalty(m: int, params: LqrParameters = DEFAULT_LQR) -> np.ndarray:
    """(m, m) regulariser of the velocity fit's unknowns [v0, a_0 .. a_{m-2}] (v0 is not penalised)."""
    band = navsim_banded_matrix(m - 1) if params.velocity_fit == "navsim" else difference_matrix(m - 1)
    r = np.concatenate([np.zeros((m - 2, 1)), band], axis=1)
    return params.jerk_penalty * (r.T @ r)


def fit_velocity_profile(poses: np.ndarray, params: LqrParameters = DEFAULT_LQR, dt: float = SIM_DT) -> np.ndarray:
    """Regularised least-squares speeds along reference poses (nuPlan's velocity fit).

    Unknowns are the initial speed and accelerations a_0..a_{M-2} with
    v_k = v_0 + dt * sum_{i<k} a_i; each displacement is modelled as
    [cos theta_k, sin theta_k] * v_k * dt; jerk (a_{i+1} - a_i) is penalised.

    Args:
        poses: (P, M + 1, 3) reference poses.

    Returns:
        (P, M) speeds v_0..v_{M-1}.
    """
    displacements = np.diff(poses[..., :2], axis=-2)  # (P, M, 2)
    m = displacements.shape[-2]
    headings = poses[..., :m, 2]
    cos, sin = np.cos(headings), np.sin(headings)
    # A: (P, 2M, M) with column 0 for v0 and columns 1..k for the accelerations before step k.
    lower = np.tril(np.ones((m, m - 1)), -1) * dt * dt  # row k has dt^2 in columns < k
    a = np.zeros((poses.shape[0], 2 * m, m))
    a[:, 0::2, 0] = cos * dt
    a[:, 1::2, 0] = sin * dt
    a[:, 0::2, 1:] = cos[..., None] * lower
    a[:, 1::2, 1:] = sin[..., None] * lower
    a_t = a.transpose(0, 2, 1)
    normal = a_t @ a + velocity_penalty(m, params)
    y = displacements.reshape(poses.shape[0], 2 * m, 1)
    # The regularised normal matrix is positive definite: a solve equals NAVSIM's pinv up to rounding.
    x = np.linalg.solve(normal, a_t @ y)[..., 0]
    return x[:, :1] + np.concatenate([np.zeros((x.shape[0], 1)), np.cumsum(x[:, 1:] * dt, axis=1)], axis=1)


def fit_curvature_profile(
    poses: np.ndarray, speeds: np.ndarray, params: LqrParameters = DEFAULT_LQR, dt: float = SIM_DT
) -> np.ndarray:
    """Regularised least-squares curvatures along reference poses (nuPlan's curvature fit).

    Unknowns are kappa_0 and curvature rates; each heading increment is modelled as
    v_k * dt * kappa_k; curvature rates and (weakly) kappa_0 are penalised.

    Returns:
        (P, M) curvatures kappa_0..kappa_{M-1}.
    """
    dheading = wrap_angle(np.diff(poses[..., 2], axis=-1))  # (P, M)
    m = dheading.shape[-1]
    lower = np.tril(np.ones((m, m - 1)), -1) * dt * dt
    a = np.zeros((poses.shape[0], m, m))
    a[:, :, 0] = speeds * dt
    a[:, :, 1:] = speeds[..., None] * lower
    q = np.diag([params.initial_curvature_penalty] + [params.curvature_rate_penalty] * (m - 1))
    a_t = a.transpose(0, 2, 1)
    x = np.linalg.solve(a_t @ a + q, a_t @ dheading[..., None])[..., 0]
    return x[:, :1] + np.concatenate([np.zeros((x.shape[0], 1)), np.cumsum(x[:, 1:] * dt, axis=1)], axis=1)


def lqr_commands(
    states: np.ndarray,
    reference: np.ndarray,
    speeds: np.ndarray,
    curvatures: np.ndarray,
    step: int,
    params: LqrParameters = DEFAULT_LQR,
    bicycle: BicycleParameters = DEFAULT_BICYCLE,
) -> tuple[np.ndarray, np.ndarray]:
    """(acceleration, steering rate) commands of the tracker at ``step`` for every proposal.

    Args:
        states: (P, 11) current states.
        reference: (P, M + 1, 3) reference poses (time-indexed).
        speeds: (P, M) fitted speed profile.
        curvatures: (P, M) fitted curvature profile.
        step: Current step index k.
    """
    dt, n = bicycle.dt, params.horizon
    m = speeds.shape[1]
    r = min(step + n, m - 1)
    v_ref = speeds[:, r]
    window = np.concatenate(
        [curvatures[:, step:r], np.repeat(curvatures[:, r : r + 1], n - (r - step), axis=1)], axis=1
    )
    v = states[:, S.VX]
    accel = (
        -(1.0 / (n * dt * params.q_longitudinal * n * dt + params.r_longitudinal))
        * (n * dt)
        * params.q_longitudinal
        * (v - v_ref)
    )
    steering_rate = _lateral_command(states, reference[:, step], accel, window, params, bicycle)
    stopping = (v_ref <= params.stopping_velocity) & (v <= params.stopping_velocity)
    accel = np.where(stopping, -params.stopping_gain * (v - v_ref), accel)
    steering_rate = np.where(stopping, 0.0, steering_rate)
    return accel, steering_rate


def _lateral_command(
    states: np.ndarray,
    ref_pose: np.ndarray,
    accel: np.ndarray,
    window: np.ndarray,
    params: LqrParameters,
    bicycle: BicycleParameters,
) -> np.ndarray:
    """The one-step LQR steering rate over the horizon's composed lateral dynamics (P,)."""
    dt, n = bicycle.dt, params.horizon
    v = states[:, S.VX]
    dx, dy = states[:, S.X] - ref_pose[:, 0], states[:, S.Y] - ref_pose[:, 1]
    lateral = -dx * np.sin(ref_pose[:, 2]) + dy * np.cos(ref_pose[:, 2])
    heading_error = wrap_angle(states[:, S.HEADING] - ref_pose[:, 2])
    x0 = np.stack([lateral, heading_error, states[:, S.STEERING]], axis=1)  # (P, 3)

    # Compose the horizon's affine dynamics. Each A_j is unit upper triangular with entries
    # (0,1) = a_j = v_j dt and (1,2) = b_j = v_j dt / L, so the product keeps that form plus a
    # (0,2) term; the composed matrix, input and offset are sums over the horizon of products
    # with "everything before step j" (exclusive cumulative sums), vectorised over j. The three
    # cumulative sums and the seven sums each run as one call on stacked rows: the same
    # per-row arithmetic (bit for bit) in fewer numpy calls, as this runs every tracked step.
    jdt = np.arange(n) * dt
    vj = v[:, None] + jdt * accel[:, None]  # (P, n)
    aj = vj * dt
    bj, gamma = aj / bicycle.wheel_base, -vj * window * dt
    input2_terms = bj * jdt
    b_before, g_before, input2_before = _exclusive_cumsum(np.stack([bj, gamma, input2_terms]))
    a_sum, b_sum, c_sum, input1, input2, g1, g2 = np.stack(
        [aj, bj, aj * b_before, aj * input2_before, input2_terms, aj * g_before, gamma]
    ).sum(axis=2)
    input3 = np.full_like(v, n * dt)
    error = np.stack(
        [
            x0[:, 0] + a_sum * x0[:, 1] + c_sum * x0[:, 2] + g1,
            x0[:, 1] + b_sum * x0[:, 2] + g2,
            x0[:, 2],
        ],
        axis=1,
    )
    b_total = np.stack([input1, input2, input3], axis=1)
    error[:, 1] = wrap_angle(error[:, 1])
    error[:, 2] = wrap_angle(error[:, 2])
    q = np.asarray(params.q_lateral)
    gain = np.sum(b_total * q * b_total, axis=1) + params.r_lateral
    return -np.sum(b_total * q * error, axis=1) / gain


def _exclusive_cumsum(values: np.ndarray) -> np.ndarray:
    """(..., n) sums of the entries before each one along the last axis (0 for the first)."""
    out = np.zeros_like(values)
    np.cumsum(values[..., :-1], axis=-1, out=out[..., 1:])
    return out


def simulate_reference(
    reference: np.ndarray,
    initial_state: np.ndarray,
    params: LqrParameters = DEFAULT_LQR,
    bicycle: BicycleParameters = DEFAULT_BICYCLE,
    steps: int | None = None,
) -> np.ndarray:
    """Track reference poses with the LQR on the kinematic bicycle (NAVSIM's ``PDMSimulator``).

    Args:
        reference: (P, M + 1, 3) reference poses at 0.1 s, starting at the initial pose.
        initial_state: (11,) or (P, 11) initial state (NAVSIM zeroes steering, yaw rate and yaw
            acceleration of the logged start; pass it that way).
        steps: Simulate only this many steps (the tracker is causal: the first ``steps`` states
            equal those of a full run); the rest of the output stays 0.

    Returns:
        (P, M + 1, 11) simulated states; index 0 is the initial state.
    """
    reference = np.asarray(reference, dtype=np.float64)
    p, length = reference.shape[0], reference.shape[1]
    states = np.zeros((p, length, 11))
    states[:, 0] = np.broadcast_to(initial_state, (p, 11))
    speeds = fit_velocity_profile(reference, params, bicycle.dt)
    curvatures = fit_curvature_profile(reference, speeds, params, bicycle.dt)
    for k in range(length - 1 if steps is None else min(steps, length - 1)):
        accel, steering_rate = lqr_commands(states[:, k], reference, speeds, curvatures, k, params, bicycle)
        states[:, k + 1] = bicycle_step(states[:, k], accel, steering_rate, bicycle)
    return states


def tracking_start_state(logged_state: np.ndarray) -> np.ndarray:
    """NAVSIM's initial state from a logged one.

    Pose, velocity and acceleration are kept; steering, steering rate, yaw rate and yaw
    acceleration are set to 0, as ``ego_status_to_ego_state`` does.
    """
    state = np.array(logged_state, dtype=np.float64, copy=True)
    state[..., [S.STEERING, S.STEERING_RATE, S.YAW_RATE, S.YAW_ACC]] = 0.0
    return state


def simulate_plans(
    plans: np.ndarray, logged_state: np.ndarray, plan_dt: float = 0.5, params: LqrParameters = DEFAULT_LQR
) -> np.ndarray:
    """Simulate plans in the ego frame from a logged state: interpolate to 10 Hz, then track.

    Args:
        plans: (P, 8, 3) plans in the ego frame of ``logged_state``.
        logged_state: (11,) the true state at planning time.
        plan_dt: Spacing of plan poses in s.
        params: Tracker constants.

    Returns:
        (P, 41, 11) simulated states.
    """
    start = tracking_start_state(logged_state)
    reference = interpolate_plan(plans, np.broadcast_to(start, (plans.shape[0], 11)), plan_dt)
    return simulate_reference(reference, start, params)
