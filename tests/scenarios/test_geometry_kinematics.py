"""Frames, boxes and the kinematic bicycle's basic behaviour."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from scenarios.geometry import box_corners, to_local, to_world, wrap_angle
from scenarios.kinematics import DEFAULT_BICYCLE, bicycle_step

finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(x=finite, y=finite, h=st.floats(-10, 10), px=finite, py=finite, ph=st.floats(-10, 10))
def test_to_local_inverts_to_world(x, y, h, px, py, ph):
    origin = np.array([x, y, h])
    pose = np.array([[px, py, ph]])
    back = to_world(to_local(pose, origin), origin)
    np.testing.assert_allclose(back[:, :2], pose[:, :2], atol=1e-8)
    assert abs(wrap_angle(back[0, 2] - ph)) < 1e-9


def test_wrap_angle_range():
    angles = wrap_angle(np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi, 0.0, 7.0]))
    assert np.all((angles > -np.pi) & (angles <= np.pi))
    assert angles[0] == np.pi and angles[1] == np.pi


def test_box_corner_order_is_navsim():
    corners = box_corners(np.array(0.0), np.array(0.0), np.array(0.0), np.array(4.0), np.array(2.0))
    np.testing.assert_allclose(corners, [[2, 1], [-2, 1], [-2, -1], [2, -1]])  # FL, RL, RR, FR


def test_bicycle_drives_straight_at_constant_speed():
    state = np.zeros(11)
    state[3] = 10.0
    for _ in range(40):
        state = bicycle_step(state, 0.0, 0.0)
    np.testing.assert_allclose(state[[0, 1, 2, 3]], [40.0, 0.0, 0.0, 10.0], atol=1e-12)


def test_bicycle_actuator_lags():
    state = np.zeros(11)
    state = bicycle_step(state, np.float64(3.0), np.float64(0.0))
    assert np.isclose(state[5], 1.0)  # a + dt/(dt + 0.2) * (3 - a): one third of the command
    state = bicycle_step(np.zeros(11), np.float64(0.0), np.float64(1.0))
    assert np.isclose(state[8], 2.0 / 3.0)  # steering rate reaches dt/(dt + 0.05) = 2/3


def test_bicycle_constant_steering_turns_at_the_model_rate():
    state = np.zeros(11)
    state[3], state[7] = 8.0, 0.1
    nxt = bicycle_step(state, 0.0, 0.0)
    assert np.isclose(nxt[2], 8.0 * np.tan(0.1) / DEFAULT_BICYCLE.wheel_base * 0.1)


def test_bicycle_is_vectorised():
    states = np.zeros((5, 3, 11))
    states[..., 3] = np.arange(15).reshape(5, 3)
    out = bicycle_step(states, np.zeros((5, 3)), np.zeros((5, 3)))
    assert out.shape == (5, 3, 11)
    np.testing.assert_allclose(out[..., 0], states[..., 3] * 0.1)
