"""NAVSIM's reactive IDM traffic: the hand cases of NAVSIM_REACTIVE_TRAFFIC.md section 7.

Each number below was confirmed by running NAVSIM's own ``NavsimIDMTrafficAgents``; the
common setup is a straight lane along +x at y = 0 with baseline vertices every 1 m, lane
polygons 2 m either side, no speed limit (10 m/s), vehicles 4.5 x 2.0 m, x the box centre.
"""

from __future__ import annotations

import numpy as np
import pytest

from scenarios.logs import EgoLog, Tracks, TrafficLights
from scenarios.navsim_idm import navsim_idm_rollout
from scenarios.roadmap import Lane, LaneShape, MapArea, RoadMap
from scenarios.scenario import Route, Scenario
from scenarios.types import AgentType, AreaLayer, Command, ScenarioType

STEPS = 41


def lane(lane_id: str, start, end, *, limit: float = 0.0, half_width: float = 2.0, connector: bool = False) -> Lane:
    """A straight lane from ``start`` to ``end`` with a baseline vertex every metre."""
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    n = round(float(np.linalg.norm(end - start))) + 1
    centerline = np.linspace(start, end, n)
    d = (end - start) / np.linalg.norm(end - start)
    normal = np.array([-d[1], d[0]]) * half_width
    return Lane(
        id=lane_id,
        centerline=centerline,
        left_boundary=centerline + normal,
        right_boundary=centerline - normal,
        width=2 * half_width,
        speed_limit=limit,
        predecessors=(),
        successors=(),
        roadblock_id=lane_id.rsplit(">", 1)[0],
        is_intersection=connector,
        light_group=-1,
        yields_to=(),
        shape=LaneShape("polyline", ()),
    )


def scene(lanes: list[Lane], objects: list[dict], areas: tuple[MapArea, ...] = ()) -> Scenario:
    """Objects: x, y, v (along ``heading``), heading, type; held still in the log (only t0 matters)."""
    n = len(objects)

    def per_step(key, default=0.0):
        return np.repeat(np.array([[o.get(key, default)] for o in objects], dtype=np.float64), STEPS, axis=1)

    heading = per_step("heading")
    speed = per_step("v")
    tracks = Tracks(
        ids=np.arange(1, n + 1, dtype=np.int64),
        agent_type=np.array([int(o.get("type", AgentType.VEHICLE)) for o in objects], dtype=np.int8),
        length=np.full(n, 4.5),
        width=np.full(n, 2.0),
        x=per_step("x"),
        y=per_step("y"),
        heading=heading,
        vx=speed * np.cos(heading),
        vy=speed * np.sin(heading),
        valid=np.ones((n, STEPS), dtype=bool),
    )
    first = lanes[0].id
    return Scenario(
        id="navsim-idm-hand",
        scenario_type=ScenarioType.FOLLOWING,
        family="hand_built",
        roadmap=RoadMap(tuple(lanes), areas),
        ego=EgoLog(np.zeros((STEPS, 11)), np.ones(STEPS, dtype=bool)),
        tracks=tracks,
        lights=TrafficLights(np.zeros(0, dtype=np.int64), np.zeros((0, STEPS), dtype=np.int8)),
        route=Route((first.rsplit(">", 1)[0],), (first,), lanes[0].centerline),
        commands=np.full(STEPS, int(Command.STRAIGHT), dtype=np.int8),
        instruction="Go straight.",
        current_index=0,
    )


def ego(x0: float, y0: float = 0.0, v: float = 0.0) -> np.ndarray:
    """(41, 11) rear-axle states: heading 0, constant velocity ``v`` along x (negative: reversing)."""
    states = np.zeros((STEPS, 11))
    states[:, 0] = x0 + v * np.arange(STEPS) * 0.1
    states[:, 1] = y0
    states[:, 3] = v
    return states


def run(lanes, objects, ego_states, areas=()):
    frames = navsim_idm_rollout(scene(lanes, objects, areas), 0, ego_states, extra_frames=0)
    assert frames.num_steps == STEPS
    return frames


def speeds(frames, row: int, times) -> list[float]:
    return [float(np.hypot(frames.vx[row, round(t * 10)], frames.vy[row, round(t * 10)])) for t in times]


def xs(frames, row: int, times) -> list[float]:
    return [float(frames.x[row, round(t * 10)]) for t in times]


ROAD = [lane("a>b>0", (0.0, 0.0), (1000.0, 0.0))]
SECONDS = (1, 2, 3, 4)


def test_h1_free_road_reaches_the_limit_or_the_default():
    frames = run(ROAD, [{"x": 100.0, "v": 5.0}], ego(100.0, 30.0))
    assert speeds(frames, 0, [0.1])[0] == pytest.approx(5.094, abs=1e-3)
    assert speeds(frames, 0, SECONDS) == pytest.approx([5.912, 6.753, 7.497, 8.126], abs=1e-3)
    assert xs(frames, 0, SECONDS) == pytest.approx([105.415, 111.713, 118.809, 126.599], abs=1e-3)
    limited = run([lane("a>b>0", (0.0, 0.0), (1000.0, 0.0), limit=15.0)], [{"x": 100.0, "v": 5.0}], ego(100.0, 30.0))
    assert speeds(limited, 0, SECONDS) == pytest.approx([5.982, 6.947, 7.887, 8.791], abs=1e-3)


def test_h2_a_follower_counts_the_headway_twice_and_sees_the_ego_box_shifted_back():
    frames = run(ROAD, [{"x": 20.0, "v": 6.0}], ego(60.0))
    assert speeds(frames, 0, [0.1, 0.2]) == pytest.approx([6.045, 6.051], abs=1e-3)
    assert speeds(frames, 0, SECONDS) == pytest.approx([5.935, 5.413, 4.612, 3.737], abs=1e-3)
    assert xs(frames, 0, SECONDS) == pytest.approx([26.023, 31.754, 36.821, 41.038], abs=1e-3)
    moving = run(ROAD, [{"x": 30.0, "v": 8.0}], ego(60.0, v=5.0))
    assert speeds(moving, 0, SECONDS) == pytest.approx([6.799, 6.250, 5.938, 5.726], abs=1e-3)
    assert xs(moving, 0, SECONDS) == pytest.approx([37.421, 43.943, 50.041, 55.878], abs=1e-3)


def test_h3_agents_stop_before_the_second_to_last_vertex_of_their_lane():
    short = [lane("a>b>0", (0.0, 0.0), (60.0, 0.0))]
    frames = run(short, [{"x": 10.0, "v": 10.0}], ego(30.0, 40.0))
    assert speeds(frames, 0, [0.1])[0] == pytest.approx(9.879, abs=1e-3)
    assert speeds(frames, 0, SECONDS) == pytest.approx([8.939, 8.004, 6.998, 5.816], abs=1e-3)
    assert xs(frames, 0, SECONDS) == pytest.approx([19.500, 28.018, 35.580, 42.063], abs=1e-3)
    late = run(short, [{"x": 45.0, "v": 10.0}], ego(30.0, 40.0))
    assert speeds(late, 0, [0.5, 1, 1.5, 2, 3, 4]) == pytest.approx([9, 8, 7, 6, 4, 2], abs=1e-6)
    assert xs(late, 0, [2, 3, 4]) == pytest.approx([59.0, 59.0, 59.0], abs=1e-9)  # frozen box, speed still > 0


@pytest.mark.parametrize(("order", "b_speeds"), [("AB", [5.0, 5.0, 5.0]), ("BA", [5.912, 6.753, 8.126])])
def test_h4_a_lane_without_a_limit_inherits_the_previous_agents(order, b_speeds):
    lanes = [lane("l1>x>0", (0.0, 0.0), (1000.0, 0.0), limit=5.0), lane("l2>x>0", (0.0, 10.0), (1000.0, 10.0))]
    a, b = {"x": 100.0, "y": 0.0, "v": 5.0}, {"x": 100.0, "y": 10.0, "v": 5.0}
    objects = [a, b] if order == "AB" else [b, a]
    rows = {"A": order.index("A"), "B": order.index("B")}
    frames = run(lanes, objects, ego(100.0, 40.0))
    assert speeds(frames, rows["B"], (1, 2, 4)) == pytest.approx(b_speeds, abs=1e-3)
    assert speeds(frames, rows["A"], (1, 2, 4)) == pytest.approx([5.0, 5.0, 5.0], abs=1e-3)


def test_h5a_who_is_simulated_frozen_absent_or_replayed():
    wide = [lane("a>b>0", (0.0, 0.0), (200.0, 0.0), half_width=4.0)]
    objects = [
        {"x": 50.0, "y": 2.5, "heading": 0.1, "v": 3.0},  # V1 simulated, snapped
        {"x": 80.0, "y": 3.5, "v": 3.0},  # V2 3.5 m off its baseline: frozen
        {"x": 120.0, "y": 10.0, "v": 3.0},  # V3 off lanes and moving: absent
        {"x": 120.0, "y": -10.0, "v": 0.0},  # V4 off lanes and stationary: frozen
        {"x": 190.0, "y": 0.0, "v": 3.0},  # V5 143 m from the ego: absent
        {"x": 60.0, "y": 5.0, "type": AgentType.PEDESTRIAN},  # replayed
    ]
    frames = run(wide, objects, ego(50.0, -30.0))
    assert (frames.x[0, 1], frames.y[0, 1], frames.heading[0, 1]) == pytest.approx((50.300, 0.0, 0.0), abs=1e-3)
    assert speeds(frames, 0, [0.1, 4.0]) == pytest.approx([3.099, 6.645], abs=1e-3)
    assert frames.x[0, 40] == pytest.approx(69.398, abs=1e-3)
    for k in range(1, STEPS):
        assert frames.valid[:, k].tolist() == [True, True, False, True, False, True], k
        assert (frames.x[1, k], frames.y[1, k], frames.vx[1, k]) == (80.0, 3.5, 3.0)
        assert (frames.x[5, k], frames.y[5, k]) == (60.0, 5.0)
    assert frames.valid[:, 0].all()  # frame 0 is the raw log


def test_h5b_a_vehicle_snapped_onto_the_ego_is_dropped_but_stays_in_frame_0():
    frames = run(ROAD, [{"x": 56.0, "v": 0.0}, {"x": 30.0, "v": 5.0}], ego(50.0))
    assert frames.valid[0, 0] and not frames.valid[0, 1:].any()
    assert speeds(frames, 1, [0.1, 4.0]) == pytest.approx([4.963, 1.236], abs=1e-3)


def test_h5c_a_reversing_ego_looks_like_a_leader_driving_forward():
    frames = run(ROAD, [{"x": 30.0, "v": 5.0}], ego(50.0, v=-3.0))
    assert speeds(frames, 0, SECONDS) == pytest.approx([3.231, 1.231, 0.243, 0.082], abs=1e-3)
    assert xs(frames, 0, SECONDS) == pytest.approx([34.308, 36.638, 37.254, 37.408], abs=1e-3)


def test_h5d_the_unwrapped_heading_puts_an_agent_on_the_opposite_connector():
    same = lane("j>k>0", (100.0, 1.08), (0.0, -3.08), connector=True)  # heading ~ -3.1
    opposite = lane("k>j>0", (0.0, 0.0), (100.0, 0.0), connector=True)
    junction = MapArea("junction0", AreaLayer.INTERSECTION, np.array([[0.0, -6.0], [100.0, -6.0], [100, 6], [0, 6]]))
    road = lane("z>y>0", (0.0, 40.0), (10.0, 40.0))  # a route lane away from the junction
    frames = run(
        [road, same, opposite], [{"x": 50.0, "y": -1.0, "heading": 3.1, "v": 5.0}], ego(50.0, -40.0), (junction,)
    )
    assert (frames.x[0, 1], frames.y[0, 1], frames.heading[0, 1]) == pytest.approx((50.5, 0.0, 0.0), abs=1e-3)
    assert frames.x[0, 40] > 55.0  # it drives +x, the wrong way


@pytest.mark.parametrize(
    ("leader_first", "leader", "follower"),
    [
        (True, [8.059, 7.859, 7.259, 6.259, 5.996, 7.562], [6.000, 4.000, 4.468]),
        (False, [7.800, 7.600, 7.000, 6.000, 5.463, 7.138], [6.000, 4.000, 3.901]),
    ],
)
def test_h6_a_follower_footprint_brakes_its_leader(leader_first, leader, follower):
    lead, back = {"x": 40.0, "v": 8.0}, {"x": 30.0, "v": 8.0}
    objects = [lead, back] if leader_first else [back, lead]
    rows = (0, 1) if leader_first else (1, 0)
    frames = run(ROAD, objects, ego(40.0, 40.0))
    assert speeds(frames, rows[0], [0.1, 0.2, 0.5, 1, 2, 4]) == pytest.approx(leader, abs=1e-3)
    assert speeds(frames, rows[1], [1, 2, 4]) == pytest.approx(follower, abs=1e-3)
    alone = run(ROAD, [lead], ego(40.0, 40.0))
    assert speeds(alone, 0, [1, 2, 4]) == pytest.approx([8.534, 8.951, 9.489], abs=1e-3)
