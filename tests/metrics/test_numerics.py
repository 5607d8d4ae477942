"""The numerics the scorer's speed rests on, pinned against their textbook forms.

The tracker composes its 10-step lateral dynamics in closed form, solves the regularised fits
with ``solve`` where NAVSIM uses ``pinv``, and applies Savitzky-Golay filters as precomputed
matrices; each must equal the slow, obvious computation.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_filter

from metrics.comfort import sg
from scenarios.geometry import wrap_angle
from scenarios.kinematics import (
    CORRECTED_LQR,
    DEFAULT_LQR,
    BicycleParameters,
    difference_matrix,
    fit_curvature_profile,
    fit_velocity_profile,
    lqr_commands,
    navsim_banded_matrix,
)
from scenarios.types import SIM_DT


def _reference(seed: int, p: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(41) * SIM_DT
    speed = 8.0 + rng.normal(0, 1.0, (p, 1)) + 0.5 * np.sin(t)
    heading = np.cumsum(rng.normal(0, 0.02, (p, 41)), axis=1)
    x = np.cumsum(speed * np.cos(heading) * SIM_DT, axis=1)
    y = np.cumsum(speed * np.sin(heading) * SIM_DT, axis=1)
    return np.stack([x, y, heading], axis=-1)


def _velocity_design(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The velocity fit's least-squares system, row by row (nuPlan's formulation)."""
    d = np.diff(poses[:, :2], axis=0)
    m = len(d)
    a = np.zeros((2 * m, m))
    for k in range(m):
        c, s = np.cos(poses[k, 2]), np.sin(poses[k, 2])
        a[2 * k, 0], a[2 * k + 1, 0] = c * SIM_DT, s * SIM_DT
        a[2 * k, 1 : k + 1], a[2 * k + 1, 1 : k + 1] = c * SIM_DT**2, s * SIM_DT**2
    return a, d.reshape(-1)


def test_navsim_banded_matrix_is_the_quirk_of_section_10():
    band = navsim_banded_matrix(39)  # accelerations a_0 .. a_38 for M = 40 displacements
    a = np.arange(1.0, 40.0)
    penalty = band @ a
    np.testing.assert_array_equal(penalty[:37], -a[:37])  # rows 0..36: -a_i
    assert penalty[37] == a[38] - a[37]  # the last row: a true difference
    np.testing.assert_array_equal(difference_matrix(39) @ a, np.diff(a))


@pytest.mark.parametrize("params", [DEFAULT_LQR, CORRECTED_LQR], ids=["navsim", "corrected"])
def test_velocity_fit_solve_equals_navsims_pinv(params):
    poses = _reference(0)
    fitted = fit_velocity_profile(poses, params)
    band = navsim_banded_matrix(39) if params.velocity_fit == "navsim" else difference_matrix(39)
    r = np.concatenate([np.zeros((38, 1)), band], axis=1)
    for i, pose in enumerate(poses):
        a, y = _velocity_design(pose)
        x = np.linalg.pinv(a.T @ a + params.jerk_penalty * r.T @ r) @ a.T @ y
        speeds = x[0] + np.concatenate([[0.0], np.cumsum(x[1:] * SIM_DT)])
        np.testing.assert_allclose(fitted[i], speeds, rtol=0, atol=1e-9)


def test_curvature_fit_solve_equals_pinv():
    poses = _reference(1)
    speeds = fit_velocity_profile(poses)
    fitted = fit_curvature_profile(poses, speeds)
    for i, pose in enumerate(poses):
        dh = wrap_angle(np.diff(pose[:, 2]))
        m = len(dh)
        a = np.zeros((m, m))
        for k in range(m):
            a[k, 0] = speeds[i, k] * SIM_DT
            a[k, 1 : k + 1] = speeds[i, k] * SIM_DT**2
        q = np.diag([DEFAULT_LQR.initial_curvature_penalty] + [DEFAULT_LQR.curvature_rate_penalty] * (m - 1))
        x = np.linalg.pinv(a.T @ a + q) @ a.T @ dh
        curvature = x[0] + np.concatenate([[0.0], np.cumsum(x[1:] * SIM_DT)])
        np.testing.assert_allclose(fitted[i], curvature, rtol=0, atol=1e-9)


def test_lateral_lqr_composition_equals_explicit_matrix_products():
    poses = _reference(2)
    speeds = fit_velocity_profile(poses)
    curvatures = fit_curvature_profile(poses, speeds)
    rng = np.random.default_rng(3)
    states = np.zeros((3, 11))
    states[:, :3] = poses[:, 7] + rng.normal(0, [0.4, 0.4, 0.05], (3, 3))
    states[:, 3] = speeds[:, 7] + rng.normal(0, 0.5, 3)
    states[:, 7] = rng.normal(0, 0.05, 3)
    step, bicycle, params = 7, BicycleParameters(), DEFAULT_LQR
    accel, steering_rate = lqr_commands(states, poses, speeds, curvatures, step)
    n, dt, wheel_base = params.horizon, bicycle.dt, bicycle.wheel_base
    for i in range(3):
        r = min(step + n, 39)
        window = list(curvatures[i, step:r]) + [curvatures[i, r]] * (n - (r - step))
        a_cmd = -(1 / (n * dt * params.q_longitudinal * n * dt + params.r_longitudinal)) * n * dt
        a_cmd *= params.q_longitudinal * (states[i, 3] - speeds[i, r])
        assert accel[i] == pytest.approx(a_cmd, abs=1e-12)
        ref = poses[i, step]
        dx, dy = states[i, 0] - ref[0], states[i, 1] - ref[1]
        x0 = np.array([-dx * np.sin(ref[2]) + dy * np.cos(ref[2]), wrap_angle(states[i, 2] - ref[2]), states[i, 7]])
        a_total, b_total, g_total = np.eye(3), np.zeros(3), np.zeros(3)
        for j in range(n):
            vj = states[i, 3] + j * dt * a_cmd
            a_j = np.eye(3) + np.array([[0, vj * dt, 0], [0, 0, vj * dt / wheel_base], [0, 0, 0]])
            a_total, b_total = a_j @ a_total, a_j @ b_total + np.array([0, 0, dt])
            g_total = a_j @ g_total + np.array([0, -vj * window[j] * dt, 0])
        error = a_total @ x0 + g_total
        error[1:] = wrap_angle(error[1:])
        q = np.diag(params.q_lateral)
        expected = -(b_total @ q @ error) / (b_total @ q @ b_total + params.r_lateral)
        assert steering_rate[i] == pytest.approx(expected, abs=1e-10)


@pytest.mark.parametrize("n", [36, 41, 55])
@pytest.mark.parametrize(
    ("window", "order", "deriv"), [(8, 2, 0), (15, 2, 1), (5, 2, 1), (5, 3, 2), (5, 2, 2), (41, 2, 0)]
)
def test_savitzky_golay_matrices_equal_scipy(n, window, order, deriv):
    values = np.random.default_rng(n + window).normal(0, 1.0, (4, n))
    w = min(window, n)
    expected = np.round(savgol_filter(values, w, order, deriv=deriv, delta=SIM_DT, axis=-1), 8)
    np.testing.assert_allclose(sg(values, window, order, deriv), expected, rtol=0, atol=2e-8)
