"""Every hand test case of NAVSIM_SCORING.md section 7, with its expected numbers."""

from __future__ import annotations

import numpy as np
import pytest

from metrics import aggregate
from metrics.collisions import no_at_fault_collision, time_to_collision
from metrics.comfort import c_signals, comfortable, extended_comfort, hc_signals
from metrics.map_metrics import (
    drivable_area_compliance,
    driving_direction_compliance,
    lane_keeping,
    traffic_light_compliance,
)
from metrics.progress import ego_progress, ego_progress_v1
from metrics.registry import MetricResult
from scenarios.kinematics import simulate_plans
from scenarios.types import AgentType

from .helpers import ego_states, inputs, layers_w, world

# ---- T1 aggregation ----


def test_t1_aggregation():
    ones = {k: 1.0 for k in ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "ec")}
    assert aggregate.epdms(ones | {"ep": 0.8}) == pytest.approx(15 / 16)
    assert aggregate.epdms(ones | {"ep": 0.75, "ec": None}) == pytest.approx(0.910714, abs=1e-6)
    assert aggregate.pdms({"nc": 1.0, "dac": 1.0, "ep_v1": 0.8, "ttc_v1": 1.0, "c": 1.0}) == pytest.approx(
        0.916667, abs=1e-6
    )
    assert aggregate.epdms(ones | {"ep": 1.0, "nc": 0.5}) == pytest.approx(0.5)


# ---- T2 simulator ----


def test_t2_simulator_straight_line():
    ego = np.zeros(11)
    ego[3] = 10.0
    plan = np.array([[5.0 * k, 0.0, 0.0] for k in range(1, 9)])
    states = simulate_plans(plan[None], ego)[0]
    np.testing.assert_allclose(states[:, 0], np.arange(41) * 1.0, atol=1e-9)
    assert states[-1, 0] == pytest.approx(40.0, abs=1e-9)
    np.testing.assert_allclose(states[:, 3], 10.0, atol=1e-9)


# ---- T3 EP ----


def _ep(raw_pdm: float, raw_agent: float, agent_mult: float = 1.0):
    states = np.concatenate([ego_states(raw_pdm / 4.0), ego_states(raw_agent / 4.0)])
    results = {
        name: MetricResult(np.array([1.0, agent_mult if name == "nc" else 1.0]), np.array([-1, -1]))
        for name in ("nc", "dac", "ddc", "tlc")
    }
    inp = inputs(states, world(layers_w()), results)
    return ego_progress(inp).value[1], ego_progress_v1(inp).value[1]


def test_t3_ego_progress():
    assert _ep(20.0, 15.0)[0] == pytest.approx(0.75)
    v2, v1 = _ep(20.0, 25.0)
    assert v2 == pytest.approx(1.0) and v1 == pytest.approx(1.0)
    assert _ep(4.0, 3.0)[0] == pytest.approx(1.0)
    v2, v1 = _ep(20.0, 15.0, agent_mult=0.0)
    assert v2 == pytest.approx(0.75) and v1 == pytest.approx(0.0)


# ---- T4 DDC ----


@pytest.mark.parametrize(("v", "expected"), [(1.5, 1.0), (3.0, 0.5), (10.0, 0.0)])
def test_t4_driving_direction(v, expected):
    states = ego_states(v, y0=3.5)
    result = driving_direction_compliance(inputs(states, world(layers_w())))
    assert result.value[0] == expected
    assert result.detail["max_off_route_m"][0] == pytest.approx(1.1 * v)


# ---- T5 LK ----


def _lk(y, layers=None):
    return lane_keeping(inputs(ego_states(10.0, y0=y), world(layers or layers_w()))).value[0]


def test_t5_lane_keeping():
    assert _lk(0.6) == 0.0
    assert _lk(0.5) == 1.0
    y = np.zeros(41)
    y[:19] = 0.6
    assert _lk(y) == 1.0
    y[:20] = 0.6
    assert _lk(y) == 0.0


def _lk_with_intersection(y: np.ndarray, intersection: bool) -> float:
    # v = 1 m/s from x = 100: the centre is inside x in (103, 104) at steps 16..25.
    layers = layers_w(intersection=(103.0, 104.0)) if intersection else layers_w()
    return lane_keeping(inputs(ego_states(1.0, x0=100.0, y0=y), world(layers))).value[0]


def test_t5_intersection_steps_are_skipped():
    y = np.where(np.arange(41) < 25, 0.6, 0.0)  # 25 steps off the centreline, 9 of them in the junction
    assert _lk_with_intersection(y, intersection=False) == 0.0
    assert _lk_with_intersection(y, intersection=True) == 1.0


def test_t5_skipped_steps_do_not_reset_the_count():
    inside = (np.arange(41) >= 16) & (np.arange(41) <= 25)
    y = np.where(inside, 0.0, 0.6)  # back on the centreline in the junction: a reset, if it counted
    assert _lk_with_intersection(y, intersection=True) == 0.0


# ---- T6 NC + TTC ----


def test_t6a_stopped_vehicle_ahead():
    w = world(layers_w(), [{"x": 9.049 + 2.0, "y": 0.0, "length": 4.0, "width": 2.0}])
    inp = inputs(ego_states(10.0), w)
    ttc = time_to_collision(inp)
    assert ttc.value[0] == 0.0 and ttc.first_step[0] == 0
    nc = no_at_fault_collision(inp)
    assert nc.value[0] == 0.0 and nc.first_step[0] in (5, 6)
    assert nc.detail["collision_type"][0] == 1  # stopped track


def test_t6b_traffic_cone_scores_half():
    w = world(layers_w(), [{"x": 9.049 + 2.0, "y": 0.0, "type": AgentType.STATIC}])
    inp = inputs(ego_states(10.0), w)
    assert no_at_fault_collision(inp).value[0] == 0.5
    assert time_to_collision(inp).value[0] == 0.0


def test_t6c_stopped_ego_rear_ended():
    w = world(layers_w(), [{"x": -8.0, "y": 0.0, "vx": 5.0}])
    inp = inputs(ego_states(0.0), w)
    nc = no_at_fault_collision(inp)
    assert nc.value[0] == 1.0
    assert time_to_collision(inp).value[0] == 1.0


def test_t6d_lateral_overlap_in_one_lane():
    w = world(layers_w(), [{"x": 1.461, "y": 2.0, "vx": 10.0}])
    inp = inputs(ego_states(10.0), w)
    assert no_at_fault_collision(inp).value[0] == 1.0
    assert time_to_collision(inp).value[0] == 1.0


def test_t6e_lateral_overlap_across_lanes():
    w = world(layers_w(), [{"x": 1.461, "y": 3.0, "vx": 10.0}])
    inp = inputs(ego_states(10.0, y0=1.0), w)
    assert inp.area.multiple_lanes[0].all()
    assert no_at_fault_collision(inp).value[0] == 0.0
    assert time_to_collision(inp).value[0] == 0.0
    assert driving_direction_compliance(inp).value[0] == 1.0
    assert lane_keeping(inp).value[0] == 0.0


# ---- T7 DAC / TLC ----


def test_t7_drivable_area():
    assert drivable_area_compliance(inputs(ego_states(10.0, y0=-1.0), world(layers_w()))).value[0] == 0.0
    assert drivable_area_compliance(inputs(ego_states(10.0, y0=0.0), world(layers_w()))).value[0] == 1.0


def test_t7_traffic_light():
    layers = layers_w(with_light=True)
    red = np.ones((50, len(layers[0].signalled)), dtype=bool)
    fast = traffic_light_compliance(inputs(ego_states(10.0), world(layers, red=red)))
    assert fast.value[0] == 0.0 and fast.first_step[0] == 26  # front reaches x = 30 at t = 2.595 s
    assert traffic_light_compliance(inputs(ego_states(5.0), world(layers, red=red))).value[0] == 1.0
    green = np.zeros_like(red)
    assert traffic_light_compliance(inputs(ego_states(10.0), world(layers, red=green))).value[0] == 1.0


# ---- T8 comfort ----


def _comfort_states(ax=0.0, yaw_rate=0.0):
    states = np.zeros((1, 41, 11))
    states[0, :, 5] = ax
    states[0, :, 2] = yaw_rate * np.arange(41) * 0.1
    return states


@pytest.mark.parametrize(
    ("ax", "yaw_rate", "ok"),
    [(3.0, 0.0, False), (-4.0, 0.0, True), (-4.05, 0.0, False), (0.0, 1.0, False), (0.0, 0.9, True)],
)
def test_t8_comfort_signals(ax, yaw_rate, ok):
    states = _comfort_states(ax, yaw_rate)
    assert comfortable(hc_signals(states))[0][0] == ok
    assert comfortable(c_signals(states))[0][0] == ok


# ---- T9 EC ----


def _ec(ax_a, ax_b, yaw_a=0.0, yaw_b=0.0):
    return extended_comfort(_comfort_states(ax_a, yaw_a), _comfort_states(ax_b, yaw_b)).value[0]


def test_t9_extended_comfort():
    assert _ec(0.0, 0.0) == 1.0
    assert _ec(1.0, 0.0) == 0.0
    assert _ec(-0.5, 0.5) == 1.0
    assert _ec(0.0, 0.0, 0.2, 0.0) == 0.0


def _wavy_states(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    states = np.zeros((1, 41, 11))
    states[0, :, 5] = np.cumsum(rng.normal(0, 0.8, 41))
    states[0, :, 2] = np.cumsum(rng.normal(0, 0.05, 41))
    return states


def test_t9_overlap_is_36_samples():
    # EC compares cur[0:36] with prev[5:41]: plans that agree there and differ only from sample 36
    # of the current frame on (the 0.5 s past the previous frame's horizon) are consistent.
    prev = _wavy_states(0)
    cur = np.zeros_like(prev)
    cur[:, :36] = prev[:, 5:]
    cur[:, 36:] = _wavy_states(1)[:, 36:] * 50.0
    assert extended_comfort(cur, prev).value[0] == 1.0
    cur[:, 35, 5] += 30.0  # the last overlapping sample counts
    assert extended_comfort(cur, prev).value[0] == 0.0
    assert extended_comfort(cur, prev).rms.shape == (1, 4)


# ---- T10 two-stage and filter ----


def test_t10_stage2_weights_and_combination():
    w_now = aggregate.stage2_weights(np.zeros(2), np.array([[0.0, 0.0], [1.0, 0.0]]))
    np.testing.assert_allclose(w_now, [0.993307, 0.006693], atol=1e-6)
    w_prev = aggregate.stage2_weights(np.zeros(2), np.array([[1.0, 0.0], [0.0, 1.0]]))
    result = aggregate.two_stage(0.8, 0.6, np.array([1.0, 0.0]), np.array([0.5, 1.0]), w_now, w_prev)
    assert result.combined == pytest.approx(0.622323, abs=1e-6)
    assert 0.8 * float(np.dot(w_now, [1.0, 0.0])) == pytest.approx(0.794646, abs=1e-6)
    far = aggregate.stage2_weights(np.zeros(2), np.array([[2.0, 0.0], [3.0, 0.0]]))
    np.testing.assert_allclose(far, [0.5, 0.5])


def test_t10_human_filter():
    agent = {"nc": 1.0, "dac": 1.0, "ddc": 0.0, "tlc": 1.0, "ep": 0.9, "ttc": 1.0, "lk": 0.0, "hc": 1.0}
    human = {"nc": 1.0, "dac": 1.0, "ddc": 0.0, "tlc": 1.0, "ep": 1.0, "ttc": 1.0, "lk": 0.0, "hc": 1.0}
    post = aggregate.human_filter(agent, human, "post_fix")
    assert aggregate.epdms(post.scored | {"ec": 1.0}) == pytest.approx(0.96875)
    assert set(post.changed) == {"ddc", "lk"}
    pre = aggregate.human_filter(agent, human, "pre_fix")
    assert aggregate.epdms(pre.scored | {"ec": 1.0}) == 0.0
    assert pre.columns["ddc"] == 1.0  # the columns change, the score does not
    half = aggregate.human_filter(agent, human | {"ddc": 0.5}, "post_fix")
    assert half.columns["ddc"] == 0.0
    off = aggregate.human_filter(agent, human, "off")
    assert off.changed == ()
