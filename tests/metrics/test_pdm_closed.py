"""PDM-Closed's parts on hand-built roads: paths, route correction, Dijkstra, the IDM and its quirks.

The full planner is checked against NAVSIM's own output in ``test_navsim_parity.py``; these
tests pin the rules of NAVSIM_SCORING.md section 11 one at a time.
"""

from __future__ import annotations

import numpy as np
import pytest

from metrics.pdm.graph import bfs_roadblocks, centerline_lanes, correct_route, road_graph
from metrics.pdm.path import PdmPath
from metrics.scoring import ScoringOptions, reference_plan
from scenarios.roadmap import MapArea, RoadMap
from scenarios.testing import straight_lane, world_w_scenario
from scenarios.types import AreaLayer


def chain_map(n: int = 4, length: float = 50.0) -> RoadMap:
    """n consecutive one-lane roadblocks r0 .. r{n-1} along +x, each ``length`` long."""
    lanes, areas = [], []
    for i in range(n):
        x0, x1 = i * length, (i + 1) * length
        lanes.append(
            straight_lane(
                f"r{i}>r{i + 1}>0",
                0.0,
                x0=x0,
                x1=x1,
                predecessors=(f"r{i - 1}>r{i}>0",) if i else (),
                successors=(f"r{i + 1}>r{i + 2}>0",) if i < n - 1 else (),
            )
        )
        ring = np.array([[x0, -1.75], [x1, -1.75], [x1, 1.75], [x0, 1.75]])
        areas.append(MapArea(f"r{i}>r{i + 1}", AreaLayer.ROADBLOCK, ring))
    return RoadMap(tuple(lanes), tuple(areas))


def pdm(scene, **kwargs):
    start = scene.current_index
    frames = scene.tracks.window(start, 1)
    return reference_plan(scene, start, scene.ego.states[start], frames, ScoringOptions(**kwargs))


def test_path_interpolation_clips_wraps_and_keeps_repeated_points():
    points = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, 3.0], [1.0, 0.0, -3.0], [3.0, 0.0, -3.0]])
    path = PdmPath(points)
    np.testing.assert_array_equal(path.progress, [0.0, 1.0, 1.0, 3.0])  # the joint point is kept
    assert path.interpolate(np.array(-5.0))[0] == pytest.approx(1e-5)  # clipped to [1e-5, L]
    assert path.interpolate(np.array(99.0))[0] == pytest.approx(3.0)
    # Headings are unwrapped before interpolating: from 3.0 to -3.0 + 2 pi, the short way round.
    heading = path.interpolate(np.array(2.0))[2]
    assert abs(heading) == pytest.approx(np.pi, abs=0.2)
    left = path.offset(1.0)
    assert left.points[0, 1] == pytest.approx(np.sin(3.0 + np.pi / 2))


def test_route_correction_fills_gaps_and_joins_a_route_the_ego_is_not_on():
    graph = road_graph(chain_map())
    on_r1 = np.array([75.0, 0.0, 0.0])
    assert correct_route(graph, on_r1, ("r1>r2", "r3>r4")) == ["r1>r2", "r2>r3", "r3>r4"]  # fix 2
    on_r0 = np.array([25.0, 0.0, 0.0])
    assert correct_route(graph, on_r0, ("r1>r2", "r2>r3")) == ["r0>r1", "r1>r2", "r2>r3"]  # fix 1, backwards
    path, found = bfs_roadblocks(graph, "r0>r1", ["r3>r4"], 30, forward=True)
    assert found and path == ["r0>r1", "r1>r2", "r2>r3", "r3>r4"]
    _, found = bfs_roadblocks(graph, "r0>r1", ["r3>r4"], 2, forward=True)
    assert not found


def test_centerline_search_stops_at_the_target_or_the_deepest_lane():
    roadmap = chain_map(6)
    graph = road_graph(roadmap)
    route = [f"r{i}>r{i + 1}" for i in range(6)]
    lanes = graph.route_lanes(route)
    assert centerline_lanes(graph, graph.lanes["r1>r2>0"], route, lanes) == [f"r{i}>r{i + 1}>0" for i in range(1, 6)]
    # The target (the route's last roadblock) is not reachable through route lanes: end at the deepest.
    partial = [lane for lane in lanes if lane != "r4>r5>0"]
    assert centerline_lanes(graph, graph.lanes["r1>r2>0"], route, partial) == ["r1>r2>0", "r2>r3>0", "r3>r4>0"]


def test_first_idm_step_brakes_at_the_comfortable_limit():
    result = pdm(world_w_scenario(speed=10.0))
    assert result.velocities[0] == 10.0
    assert result.velocities[1] == pytest.approx(10.0 - 0.3)  # the all-zero lead record at step 1
    assert result.poses.shape == (51, 3) and result.velocities[-1] > result.velocities[1]


def test_a_car_behind_is_never_a_lead_but_one_passing_through_is():
    # NAVSIM keeps an object only if its centroid projects ahead of the rear axle (section 11.9):
    # a slow follower entering the corridor from behind changes nothing ...
    alone = pdm(world_w_scenario(speed=10.0))
    slow = pdm(world_w_scenario(speed=10.0, boxes=[{"x": -12.0, "y": 0.0, "vx": 2.0}]))  # x = -8 m at t0
    np.testing.assert_allclose(slow.velocities, alone.velocities)
    # ... until the constant-velocity forecast carries a faster one past the rear axle: gap 0, braking.
    overtaken = pdm(world_w_scenario(speed=10.0, boxes=[{"x": -34.0, "y": 0.0, "vx": 14.0}]))  # -6 m at t0
    assert overtaken.velocities[30] < alone.velocities[30] - 3.0


def test_one_lead_record_is_reused_across_the_speed_proposals_of_a_path():
    # A 10 m/s follower overtakes the slow proposals (it becomes their lead), never the fast one;
    # but the fast proposal inherits the lead's 10 m/s as the speed of its path end, so it brakes
    # less for the end of the road than it would alone (NAVSIM's reused-record quirk).
    alone = pdm(world_w_scenario(speed=10.0))
    followed = pdm(world_w_scenario(speed=10.0, boxes=[{"x": -28.0, "y": 0.0, "vx": 10.0}]))  # -8 m at t0
    assert followed.best == alone.best == 4
    np.testing.assert_allclose(followed.velocities[:24], alone.velocities[:24])
    assert np.all(followed.velocities[24:] > alone.velocities[24:])


def test_a_red_connector_on_the_route_stops_the_ego_short_of_it():
    red = pdm(world_w_scenario(speed=10.0, with_light=True, light_state=2))
    front = red.poses[:, 0] + 4.049
    assert front.max() < 30.0  # the connector starts at x = 30
    green = pdm(world_w_scenario(speed=10.0, with_light=True, light_state=0))
    assert green.poses[-1, 0] > 40.0


def test_proposals_are_ordered_centreline_right_left():
    result = pdm(world_w_scenario(speed=10.0))
    lateral = result.proposal_poses[:, 20, 1]
    np.testing.assert_allclose(lateral[:5], 0.0, atol=1e-9)
    np.testing.assert_allclose(lateral[5:10], -1.0, atol=1e-9)
    np.testing.assert_allclose(lateral[10:], 1.0, atol=1e-9)
    assert result.best < 5  # the offsets fail lane keeping
