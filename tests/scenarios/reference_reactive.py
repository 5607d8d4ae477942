"""Reactive traffic: a scene's logged vehicles become IDM drivers that react to the ego.

From a start step, every logged vehicle becomes a highway-env IDM driver (``TrafficVehicle``) at
its logged state, on the lane graph rebuilt from the stored map, following the roadblocks it
drove in the log and changing lanes when the log did. Pedestrians, bicycles and static objects
keep replaying the log, as in NAVSIM. Vehicles that appear later in the log enter at their
logged state; lights follow the log. highway-env's collision handling stays off.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from scenarios.geometry import wrap_angle
from scenarios.hwenv import (
    FastRoad,
    IdmParameters,
    ProxyVehicle,
    RoadUser,
    TrafficControl,
    TrafficVehicle,
    lane_id_of,
    network_from_roadmap,
)
from scenarios.logs import Tracks
from scenarios.scenario import Scenario
from scenarios.types import EGO, SIM_DT, AgentType, LightState

LANE_CHANGE_LEAD = 1.5  # s before the logged lane switch that the scripted change begins


def _connected(route: list) -> list:
    """Cut a route at the first roadblock that does not start where the previous one ends."""
    for i in range(1, len(route)):
        if route[i][0] != route[i - 1][1]:
            return route[:i]
    return route


class ReactiveTraffic:
    """Background traffic simulation from ``start`` on.

    Args:
        scenario: The scene.
        start: Log step the simulation starts at.
        initial: Agent states at ``start`` (a one-step ``Tracks``; default: the log's). Closed-loop
            stage 2 passes the states the reactive simulation reached.
    """

    def __init__(self, scenario: Scenario, start: int, initial: Tracks | None = None) -> None:
        self.scenario = scenario
        self.step_index = start
        self.road = FastRoad(
            network_from_roadmap(scenario.roadmap),
            np_random=np.random.RandomState(0),
            neighbour_vehicles_connected_lanes=True,
        )
        self.control = TrafficControl(scenario.roadmap, self._light_state)
        self.drivers: dict[int, TrafficVehicle] = {}
        self.proxies: dict[int, ProxyVehicle] = {}
        self.ego = ProxyVehicle(self.road, np.zeros(2), 0.0, 0.0, EGO.length, EGO.width)
        self.road.vehicles.append(self.ego)
        self._users: list[RoadUser] = []
        self.state = initial if initial is not None else scenario.tracks.at(start)
        self._refresh_population(self.state)

    # -- time and lights -------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Scene time of the current step."""
        return (self.step_index - self.scenario.current_index) * SIM_DT

    def _light_state(self, group: int) -> LightState:
        step = min(self.step_index, self.scenario.num_steps - 1)
        return self.scenario.lights.state_of(group, step)

    # -- population ------------------------------------------------------------------------

    def _refresh_population(self, state: Tracks) -> None:
        """Add drivers and proxies for agents valid now; drop those that left the log."""
        tracks = self.scenario.tracks
        for row in range(tracks.num_agents):
            present = bool(state.valid[row, 0])
            known = row in self.drivers or row in self.proxies
            if present and not known:
                if tracks.agent_type[row] == AgentType.VEHICLE:
                    self._add_driver(row, state)
                else:
                    self._add_proxy(row, state)
            elif not present and known:
                self._remove(row)

    def _add_driver(self, row: int, state: Tracks) -> None:
        tracks = self.scenario.tracks
        position = np.array([state.x[row, 0], state.y[row, 0]])
        speed = float(np.hypot(state.vx[row, 0], state.vy[row, 0]))
        params = self._params(row)
        vehicle = TrafficVehicle(
            self.road,
            position,
            float(state.heading[row, 0]),
            speed,
            params,
            self.control,
            length=float(tracks.length[row]),
            width=float(tracks.width[row]),
            enable_lane_change=False,
        )
        vehicle.route, vehicle.script = self._route_and_script(row, vehicle)
        vehicle.clock = lambda: self.time_s
        vehicle.users = lambda: self._users
        self.road.vehicles.append(vehicle)
        self.drivers[row] = vehicle

    def _add_proxy(self, row: int, state: Tracks) -> None:
        tracks = self.scenario.tracks
        proxy = ProxyVehicle(
            self.road,
            np.array([state.x[row, 0], state.y[row, 0]]),
            float(state.heading[row, 0]),
            float(np.hypot(state.vx[row, 0], state.vy[row, 0])),
            float(tracks.length[row]),
            float(tracks.width[row]),
        )
        self.road.objects.append(proxy)
        self.proxies[row] = proxy

    def _remove(self, row: int) -> None:
        if row in self.drivers:
            self.road.vehicles.remove(self.drivers.pop(row))
        else:
            self.road.objects.remove(self.proxies.pop(row))

    def _params(self, row: int) -> IdmParameters:
        """Calm IDM driving at the fastest speed the vehicle reached in the log (or near the limit)."""
        t = self.scenario.tracks
        future = t.valid[row, self.step_index :]
        speeds = np.hypot(t.vx[row, self.step_index :], t.vy[row, self.step_index :])[future]
        lane = self.road.network.get_closest_lane_index(
            np.array([t.x[row, self.step_index], t.y[row, self.step_index]])
        )
        limit = self.road.network.get_lane(lane).speed_limit
        target = max(float(speeds.max()) if speeds.size else 0.0, 0.8 * limit, 2.0)
        return IdmParameters(
            target_speed=target, time_headway=1.5, min_gap=2.5, comfort_acc=1.5, comfort_decel=3.0, politeness=0.0
        )

    def _route_and_script(self, row: int, vehicle: TrafficVehicle) -> tuple[list, list]:
        """Roadblocks the vehicle drove in the log, and one lane change if it changed lanes."""
        t = self.scenario.tracks
        # Every 0.5 s is enough to see which roadblocks and lanes the vehicle used.
        steps = (np.flatnonzero(t.valid[row, self.step_index :]) + self.step_index)[::5]
        first = vehicle.lane_index
        route, script = [first], []
        network = self.road.network
        for k in steps:
            lane = network.get_closest_lane_index(np.array([t.x[row, k], t.y[row, k]]), float(t.heading[row, k]))
            if lane[:2] != route[-1][:2]:
                if lane[0] != route[-1][1]:  # a roadblock was skipped between samples: fill it in
                    path = network.shortest_path(route[-1][1], lane[0])
                    route += [(a, b, None) for a, b in itertools.pairwise(path)]
                route.append((lane[0], lane[1], None))
            elif not script and lane[:2] == first[:2] and lane[2] != first[2]:
                t_switch = (k - self.scenario.current_index) * SIM_DT
                script.append((t_switch - LANE_CHANGE_LEAD, 1e9, "lane", lane[2]))
        return _connected(route), script

    # -- stepping --------------------------------------------------------------------------

    def _road_users(self) -> list[RoadUser]:
        users = []
        for vehicle in self.drivers.values():
            users.append(
                (
                    vehicle,
                    lane_id_of(vehicle.lane_index),
                    vehicle.lane.local_coordinates(vehicle.position)[0],
                    vehicle.speed,
                    vehicle.LENGTH,
                )
            )
        ego = self.ego
        users.append(
            (ego, lane_id_of(ego.lane_index), ego.lane.local_coordinates(ego.position)[0], ego.speed, ego.LENGTH)
        )
        return users

    def tick(self, ego_state: np.ndarray) -> Tracks:
        """Advance 0.1 s with the ego at ``ego_state`` (rear axle, 11 floats) now.

        Returns:
            Every track's state one step later.
        """
        c = EGO.rear_axle_to_center
        center = ego_state[:2] + c * np.array([np.cos(ego_state[2]), np.sin(ego_state[2])])
        self.ego.set_state(center, float(ego_state[2]), float(ego_state[3]))
        self._users = self._road_users()
        self.road.act()
        for vehicle in self.drivers.values():
            if vehicle.speed + vehicle.action["acceleration"] * SIM_DT < 0.0:  # highway-env would reverse
                vehicle.action["acceleration"] = -vehicle.speed / SIM_DT
        self.road.step(SIM_DT)
        self.step_index += 1
        logged = self.scenario.tracks.at(self.step_index)
        self._refresh_population(self._presence(logged))
        for row, proxy in self.proxies.items():
            proxy.set_state(
                np.array([logged.x[row, 0], logged.y[row, 0]]),
                float(logged.heading[row, 0]),
                float(np.hypot(logged.vx[row, 0], logged.vy[row, 0])),
            )
        self.state = self._snapshot(logged)
        return self.state

    def _presence(self, logged: Tracks) -> Tracks:
        """Who exists next step: simulated vehicles stay until their road ends; the rest follow the log."""
        valid = logged.valid.copy()
        for row, vehicle in self.drivers.items():
            lane = vehicle.lane
            ended = (
                not self.road.network.graph.get(vehicle.lane_index[1])
                and lane.local_coordinates(vehicle.position)[0] > lane.length - vehicle.LENGTH
            )
            valid[row, 0] = not ended
        return dataclasses.replace(logged, valid=valid)

    def _snapshot(self, logged: Tracks) -> Tracks:
        x, y, h = logged.x.copy(), logged.y.copy(), logged.heading.copy()
        vx, vy = logged.vx.copy(), logged.vy.copy()
        valid = logged.valid.copy()
        for row, vehicle in self.drivers.items():
            x[row, 0], y[row, 0] = vehicle.position
            h[row, 0] = float(wrap_angle(vehicle.heading))
            vx[row, 0], vy[row, 0] = vehicle.velocity
            valid[row, 0] = True
        for values in (x, y, h, vx, vy):
            values[~valid] = 0.0
        return dataclasses.replace(logged, x=x, y=y, heading=h, vx=vx, vy=vy, valid=valid)


def extrapolated(last: Tracks, extra_frames: int) -> list[Tracks]:
    """``extra_frames`` one-step frames after ``last``, moving its valid agents at constant velocity."""
    return [
        dataclasses.replace(
            last,
            x=np.where(last.valid, last.x + last.vx * k * SIM_DT, 0.0),
            y=np.where(last.valid, last.y + last.vy * k * SIM_DT, 0.0),
        )
        for k in range(1, extra_frames + 1)
    ]


def reactive_rollout(scenario: Scenario, start: int, ego_states: np.ndarray, extra_frames: int = 9) -> Tracks:
    """Agents reacting to a given ego trajectory: frame 0 at ``start`` (the log), one per ego state.

    Frames past the ego trajectory (``extra_frames``, for v1's TTC) extrapolate the last frame at
    constant velocity.
    """
    traffic = ReactiveTraffic(scenario, start)
    frames = [traffic.state]
    for state in ego_states[:-1]:
        frames.append(traffic.tick(state))
    return Tracks.concat(frames + extrapolated(frames[-1], extra_frames))
