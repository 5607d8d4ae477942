"""The highway-env bridge: exact rebuilds, identical fast searches, lights and right of way."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.road import Road, RoadNetwork
from hypothesis import given, settings
from hypothesis import strategies as st

from scenarios.generation import roads
from scenarios.generation.export import to_roadmap
from scenarios.hwenv import FastRoad, IdmParameters, TrafficControl, TrafficVehicle, network_from_roadmap
from scenarios.testing import world_w_map
from scenarios.types import LightState

BUILDERS = [
    roads.straight_highway,
    roads.curved_highway,
    roads.merge_highway,
    roads.four_way,
    roads.t_junction,
    roads.roundabout,
]


@pytest.mark.parametrize("builder", BUILDERS, ids=lambda b: b.__name__)
def test_network_rebuilt_from_the_stored_map_matches(builder):
    design = builder(np.random.default_rng(11))
    roadmap = to_roadmap(design)
    rebuilt = network_from_roadmap(roadmap)
    for start, ends in design.network.graph.items():
        for end, lanes in ends.items():
            for idx, lane in enumerate(lanes):
                other = rebuilt.get_lane((start, end, idx))
                for s in np.linspace(0, lane.length, 7):
                    np.testing.assert_allclose(lane.position(s, 0.7), other.position(s, 0.7), atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), which=st.integers(0, len(BUILDERS) - 1))
def test_fast_closest_lane_equals_highway_env(seed, which):
    design = BUILDERS[which](np.random.default_rng(seed % 7))
    net = design.network
    rng = np.random.default_rng(seed)
    lanes = net.lanes_list()
    lane = lanes[int(rng.integers(len(lanes)))]
    point = lane.position(rng.uniform(-5, lane.length + 5), rng.uniform(-5, 5))
    heading = float(rng.uniform(-np.pi, np.pi))
    assert net.get_closest_lane_index(point, heading) == RoadNetwork.get_closest_lane_index(net, point, heading)
    assert net.get_closest_lane_index(point) == RoadNetwork.get_closest_lane_index(net, point)


def test_fast_neighbour_search_equals_highway_env(generated_scenes):
    from scenarios.generation.recipes import RECIPES
    from scenarios.generation.world import World
    from scenarios.types import ScenarioType

    for scene_type in (ScenarioType.MERGE, ScenarioType.ROUNDABOUT, ScenarioType.CROSSING):
        rng = np.random.default_rng(4)
        world = World(RECIPES[scene_type](rng).spec, rng)
        for k in range(40):
            world._tick()
            if k % 8:
                continue
            for vehicle in world.road.vehicles:
                fast = FastRoad.neighbour_vehicles(world.road, vehicle, vehicle.lane_index)
                slow = Road.neighbour_vehicles(world.road, vehicle, vehicle.lane_index)
                assert fast[0] is slow[0] and fast[1] is slow[1]


def test_traffic_vehicle_stops_at_red_and_goes_on_green():
    roadmap = world_w_map(with_light=True)
    state = {"light": LightState.RED}
    control = TrafficControl(roadmap, lambda group: state["light"])
    road = FastRoad(network_from_roadmap(roadmap))
    lane = road.network.get_lane(("a", "b", 0))
    car = TrafficVehicle(road, lane.position(20.0, 0.0), 0.0, 10.0, IdmParameters(target_speed=12.0), control)
    car.route = [("a", "b", 0), ("b", "c", 0), ("c", "d", 0)]
    road.vehicles.append(car)
    for _ in range(150):
        road.act()
        road.step(0.1)
    front = car.position[0] + car.LENGTH / 2
    assert car.speed < 0.05 and 26.0 < front < 30.0  # stopped before the stop line at x = 30
    state["light"] = LightState.GREEN
    for _ in range(60):
        road.act()
        road.step(0.1)
    assert car.position[0] > 40.0 and car.speed > 5.0
