"""Property tests: ranges, rigid-transform invariance, DAC as corner containment, comfort thresholds, tracking."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from metrics.comfort import JERK, LAT_ACCEL, LON_ACCEL, LON_JERK, SIGNALS, YAW_ACCEL, YAW_RATE, comfortable, hc_signals
from metrics.map_metrics import drivable_area_compliance
from metrics.registry import METRICS
from metrics.scorer import score_proposals
from metrics.scoring import score_frame
from metrics.world import ego_corners, scoring_world
from scenarios.kinematics import simulate_plans, simulate_reference
from scenarios.suites import load_suite
from scenarios.transform import transform_scenario

from .helpers import ego_states, inputs, layers_w, world

ALLOWED = {"binary": {0.0, 1.0}, "ternary": {0.0, 0.5, 1.0}}


@pytest.fixture(scope="module")
def scenes():
    suite = load_suite("mini")
    return [suite.load(i) for i in suite.scene_ids[::3]]


def _noisy_plans(scene, rng, count):
    base = scene.human_future_poses
    scale = rng.uniform(0.0, 2.0)
    noise = rng.normal(0.0, 1.0, (count, 8, 3)) * np.array([2.0, 1.0, 0.1]) * scale
    return base[None] + np.cumsum(noise, axis=1) * 0.3


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), which=st.integers(0, 7))
def test_every_subscore_is_in_its_allowed_set(scenes, seed, which):
    scene = scenes[which % len(scenes)]
    rng = np.random.default_rng(seed)
    states = simulate_plans(_noisy_plans(scene, rng, 6), scene.current_ego_state)
    results, _ = score_proposals(states, scoring_world(scene))
    for name, result in results.items():
        values = result.value
        assert values.shape == (6,) and np.all(np.isfinite(values)), name
        kind = METRICS.get(name).values
        if kind == "unit":
            assert np.all((values >= 0.0) & (values <= 1.0)), name
        else:
            assert set(np.unique(values)) <= ALLOWED[kind], name


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(angle=st.floats(-np.pi, np.pi), dx=st.floats(-500, 500), dy=st.floats(-500, 500), which=st.integers(0, 7))
def test_scores_are_invariant_to_a_rigid_transform_of_the_world(scenes, angle, dx, dy, which):
    scene = scenes[which % len(scenes)]
    moved = transform_scenario(scene, angle, (dx, dy))
    moved.validate()
    plan = scene.human_future_poses
    a, b = score_frame(scene, plan), score_frame(moved, plan)
    for name, value in a.subscores.items():
        assert b.subscores[name] == pytest.approx(value, abs=1e-6), name
    assert b.epdms == pytest.approx(a.epdms, abs=1e-6) and b.pdms == pytest.approx(a.pdms, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(y0=st.floats(-3.0, 6.5), v=st.floats(0.0, 30.0), dy=st.floats(-0.3, 0.3), x0=st.floats(-60.0, 40.0))
def test_dac_is_zero_exactly_when_a_corner_leaves_the_drivable_area(y0, v, dy, x0):
    states = ego_states(v, x0=x0, y0=y0 + dy * np.arange(41) / 40.0)
    w = world(layers_w())
    dac = drivable_area_compliance(inputs(states, w)).value[0]
    union = shapely.union_all(list(w.layers.drivable))
    corners = ego_corners(states[0]).reshape(-1, 2)
    outside = not shapely.contains_xy(union, corners[:, 0], corners[:, 1]).all()
    assert (dac == 0.0) == outside


BOUNDS = {
    "lon_accel": LON_ACCEL,
    "lat_accel": LAT_ACCEL,
    "jerk": JERK,
    "lon_jerk": LON_JERK,
    "yaw_accel": YAW_ACCEL,
    "yaw_rate": YAW_RATE,
}


def _signal_states(signal: str, value: float) -> np.ndarray:
    """41 states whose named comfort signal is the constant ``value``."""
    states = np.zeros((1, 41, 11))
    t = np.arange(41) * 0.1
    if signal == "lon_accel":
        states[0, :, 5] = value
    elif signal == "lat_accel":
        states[0, :, 6] = value
    elif signal == "jerk":
        states[0, :, 6] = value * t  # |a| grows at `value` while ax stays 0
    elif signal == "lon_jerk":
        states[0, :, 5] = value * t
    elif signal == "yaw_rate":
        states[0, :, 2] = value * t
    elif signal == "yaw_accel":
        states[0, :, 2] = 0.5 * value * t**2
    return states


@pytest.mark.parametrize("signal", SIGNALS)
@pytest.mark.parametrize("side", ["min", "max"])
def test_comfort_thresholds_on_both_sides(signal, side):
    """Just inside a bound passes, just outside fails; a value exactly at the bound fails (strict)."""
    low, high = BOUNDS[signal]
    edge = low if side == "min" else high
    if signal == "jerk" and side == "min":
        pytest.skip("|a| starts at 0, so its rate cannot be driven to the lower bound without passing through |a| = 0")
    index = SIGNALS.index(signal)
    # Signals are linear in the input; even Savitzky-Golay windows bend ramps near the edges,
    # so scale the input by the unit response's peak to put the signal's extreme on the bound.
    unit = hc_signals(_signal_states(signal, 1.0 if edge > 0 else -1.0))[signal][0]
    peak = np.max(np.abs(unit))
    sign = 1.0 if edge > 0 else -1.0

    def passes(scale: float) -> bool:
        return bool(comfortable(hc_signals(_signal_states(signal, sign * abs(edge) * scale / peak)))[1][0, index])

    assert passes(0.999) and not passes(1.001)
    if signal in ("lon_accel", "lat_accel", "yaw_rate"):
        assert not passes(1.0)  # strict: exactly on the bound is outside


@settings(max_examples=40, deadline=None)
@given(v=st.floats(0.0, 30.0), heading=st.floats(-np.pi, np.pi))
def test_tracker_follows_straight_lines(v, heading):
    t = np.arange(41) * 0.1
    ref = np.stack([v * t * np.cos(heading), v * t * np.sin(heading), np.full(41, heading)], axis=1)[None]
    start = np.zeros(11)
    start[2], start[3] = heading, v
    states = simulate_reference(ref, start)
    assert np.max(np.hypot(*(states[0, :, :2] - ref[0, :, :2]).T)) < 1e-6
    assert np.max(np.abs(states[0, :, 3] - v)) < 1e-6


@settings(max_examples=40, deadline=None)
@given(radius=st.floats(15.0, 500.0), v=st.floats(2.0, 25.0), sign=st.sampled_from([-1.0, 1.0]))
def test_tracker_follows_constant_curvature_arcs(radius, v, sign):
    if v * v / radius > 3.0:  # beyond comfortable lateral acceleration the LQR visibly lags
        v = float(np.sqrt(3.0 * radius))
    w = sign * v / radius
    t = np.arange(41) * 0.1
    ref = np.stack([radius * np.sin(abs(w) * t), sign * radius * (1 - np.cos(w * t)), w * t], axis=1)[None]
    start = np.zeros(11)
    start[3], start[7], start[9] = v, np.arctan(sign * 3.089 / radius), w
    states = simulate_reference(ref, start)
    assert np.max(np.hypot(*(states[0, :, :2] - ref[0, :, :2]).T)) < 0.2 + 0.012 * v * v / radius * 10
    assert abs(np.angle(np.exp(1j * (states[0, -1, 2] - ref[0, -1, 2])))) < 0.03
