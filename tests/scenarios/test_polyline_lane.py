"""Polyline lanes: hand-built geometry, and the vectorised tables giving the per-lane answers bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.lane import StraightLane
from highway_env.road.road import RoadNetwork

from scenarios import polyline_lane as P
from scenarios.lane_arrays import POLYLINE, STRAIGHT, lane_arrays

# An L: 10 m east, then 10 m north.
L_SHAPE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])


def test_arc_length_and_offset_on_an_l():
    lane = P.PolylineLane(L_SHAPE, width=4.0)
    assert lane.length == 20.0
    assert lane.local_coordinates(np.array([5.0, 1.0])) == (5.0, 1.0)  # left of the first leg
    assert lane.local_coordinates(np.array([11.0, 5.0])) == (15.0, -1.0)  # right of the second leg
    s, r = lane.local_coordinates(np.array([-3.0, 0.5]))  # before the start: the lane extends straight
    assert (s, r) == (-3.0, 0.5)
    s, r = lane.local_coordinates(np.array([10.0, 14.0]))  # past the end likewise
    assert (s, r) == (24.0, 0.0)


def test_position_inverts_local_coordinates():
    lane = P.PolylineLane(L_SHAPE, width=4.0)
    for s, r in [(2.0, 1.5), (12.5, -1.0), (19.0, 0.3)]:
        assert lane.local_coordinates(lane.position(s, r)) == pytest.approx((s, r), abs=1e-12)
    np.testing.assert_allclose(lane.position(15.0, 2.0), [8.0, 5.0])


def test_heading_is_interpolated_between_segment_midpoints():
    lane = P.PolylineLane(L_SHAPE)
    assert lane.heading_at(0.0) == 0.0 and lane.heading_at(5.0) == 0.0
    assert lane.heading_at(10.0) == pytest.approx(np.pi / 4)  # halfway between midpoints 5 and 15
    assert lane.heading_at(15.0) == pytest.approx(np.pi / 2) and lane.heading_at(30.0) == pytest.approx(np.pi / 2)


def test_repeated_points_are_refused():
    with pytest.raises(ValueError, match="distinct consecutive points"):
        P.polyline_tables(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]))


def _random_polyline(rng) -> np.ndarray:
    n = int(rng.integers(2, 25))
    heading = np.cumsum(rng.normal(0.0, 0.25, n - 1))
    step = rng.uniform(0.3, 4.0, n - 1)
    moves = np.stack([np.cos(heading) * step, np.sin(heading) * step], axis=1)
    return np.concatenate([[[0.0, 0.0]], np.cumsum(moves, axis=0)])


def test_padded_tables_answer_as_each_lane_alone():
    rng = np.random.default_rng(7)
    lines = [_random_polyline(rng) for _ in range(12)]
    tables = [P.polyline_tables(v) for v in lines]
    padded = P.pad_tables(tables, width=30)
    points = rng.uniform(-15.0, 40.0, size=(60, 2))
    s_all, r_all = P.project(padded, points[:, None, :])
    for k, t in enumerate(tables):
        s, r = P.project_one(t, points)
        assert np.array_equal(s, s_all[:, k]) and np.array_equal(r, r_all[:, k])
        headings = P.heading_at(padded, np.broadcast_to(s_all, (60, 12)))
        assert np.array_equal(headings[:, k], [P.heading_one(t, float(x)) for x in s])


def test_lane_arrays_take_polyline_lanes_with_the_lanes_own_answers():
    rng = np.random.default_rng(3)
    network = RoadNetwork()
    network.add_lane("a", "b", StraightLane([0.0, 0.0], [30.0, 0.0]))
    lanes = [P.PolylineLane(_random_polyline(rng) + [30.0, 0.0]) for _ in range(3)]
    for k, lane in enumerate(lanes):
        network.add_lane("b", f"c{k}", lane)
    table = lane_arrays(network)
    assert list(table.kind) == [STRAIGHT, POLYLINE, POLYLINE, POLYLINE]
    points = rng.uniform(-5.0, 50.0, size=(40, 2))
    for row, lane in enumerate(lanes, start=1):
        s, r = table.local(np.full(40, row), points)
        expected = np.array([lane.local_coordinates(p) for p in points])
        assert np.array_equal(s, expected[:, 0]) and np.array_equal(r, expected[:, 1])
        assert np.array_equal(table.heading_at(np.full(40, row), s), [lane.heading_at(x) for x in s])
    best = table.closest(points, None, np.arange(4)[None])
    costs = [
        [abs(r) + max(s - ln.length, 0) + max(-s, 0) for s, r in map(ln.local_coordinates, points)]
        for ln in [network.get_lane(("a", "b", 0)), *lanes]
    ]
    assert np.array_equal(best, np.argmin(np.array(costs), axis=0))


def test_beyond_a_bend_the_offset_is_the_distance_to_the_vertex():
    # Outside the L's corner, east of (10, 0) and south of the second leg's start: the line offset
    # of the first leg would say 0.5 m; the point is 5.02 m from the lane.
    lane = P.PolylineLane(L_SHAPE)
    s, r = lane.local_coordinates(np.array([15.0, -0.5]))
    assert s == 10.0 and r == pytest.approx(-np.hypot(5.0, 0.5))


def test_pruned_closest_lane_search_equals_the_full_search():
    rng = np.random.default_rng(11)
    network = RoadNetwork()
    for k in range(30):
        network.add_lane(f"a{k}", f"b{k}", P.PolylineLane(_random_polyline(rng) + rng.uniform(-150, 150, 2)))
    table = lane_arrays(network)
    points = rng.uniform(-170.0, 170.0, size=(300, 2))
    headings = rng.uniform(-np.pi, np.pi, 300)
    candidates = np.arange(30)[None]
    pruned = table.closest(points, headings, candidates)
    full = table._closest(points, headings, np.broadcast_to(candidates, (300, 30)))[0]
    assert np.array_equal(pruned, full)
    for point, heading, row in zip(points[:60], headings[:60], pruned[:60], strict=True):
        assert network.get_closest_lane_index(point, heading) == table.index[row]
