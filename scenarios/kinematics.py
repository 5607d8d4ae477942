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
    out[..., S.STEERING] = np.clip(steering + steering_rate_new * dt, -params.max_steering, params.max_steering)
    out[..., S.STEERING_RATE] = steering_rate_new
    out[..., S.YAW_RATE] = out[..., S.VX] * np.tan(out[..., S.STEERING]) / params.wheel_base
    out[..., S.YAW_ACC] = (out[..., S.YAW_RATE] - states[..., S.YAW_RATE]) / dt
    return out
