"""The generation world: highway-env traffic, lights, walkers, statics and the expert, logged at 10 Hz."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from highway_env.vehicle.objects import Obstacle as HwObstacle

from scenarios.generation.expert import Expert, ExpertConfig, Obstacle
from scenarios.generation.roads import LaneIndex, RoadDesign
from scenarios.generation.signals import SignalPlan
from scenarios.geometry import wrap_angle
from scenarios.hwenv import FastRoad, IdmParameters, ProxyVehicle, RoadUser, TrafficControl, TrafficVehicle, lane_id_of
from scenarios.paths import ReferencePath
from scenarios.roadmap import RoadMap
from scenarios.types import EGO, FUTURE_STEPS, HISTORY_STEPS, SIM_DT, AgentType, LightState
from scenarios.types import StateIndex as S

WARMUP_STEPS = 10
"""Simulated steps before logging starts, so IDM traffic settles."""

LOG_DECIMALS = 6
"""Logged floats are rounded to 1e-6 (m, rad, m/s): smaller files, exact round trips."""


@dataclasses.dataclass
class VehicleSpec:
    """A background vehicle at simulation start.

    Attributes:
        lane: highway-env lane index it starts on.
        s: Arc length of its centre along that lane in m.
        speed: Initial speed in m/s.
        params: IDM/MOBIL parameters.
        route: Lane indices it will drive (starting with ``lane``).
        length: Box length in m.
        width: Box width in m.
        script: (t_start, t_end, "accel" | "lane", value) overrides in scene time.
        lane_changes: Whether MOBIL may change lanes.
    """

    lane: LaneIndex
    s: float
    speed: float
    params: IdmParameters
    route: list[LaneIndex]
    length: float = 4.6
    width: float = 1.9
    script: list = dataclasses.field(default_factory=list)
    lane_changes: bool = True


@dataclasses.dataclass
class StaticSpec:
    """A static object (a parked or broken-down vehicle, cones, a barrier)."""

    x: float
    y: float
    heading: float
    length: float
    width: float
    agent_type: AgentType


@dataclasses.dataclass
class WalkerSpec:
    """A pedestrian walking a straight line from ``start`` to ``end`` from scene time ``t_start``."""

    start: np.ndarray
    end: np.ndarray
    speed: float
    t_start: float


@dataclasses.dataclass
class EgoSpec:
    """The expert at simulation start: its path, arc length along it, speed and style."""

    path: ReferencePath
    s: float
    speed: float
    config: ExpertConfig


@dataclasses.dataclass
class SpawnerSpec:
    """Vehicles entering the map at the start of ``lane`` at ``rate`` per second."""

    lane: LaneIndex
    rate: float
    make: Callable[[np.random.Generator], VehicleSpec]


@dataclasses.dataclass
class SceneSpec:
    """Everything a recipe decides about a scene before simulation."""

    design: RoadDesign
    roadmap: RoadMap
    plan: SignalPlan | None
    ego: EgoSpec
    vehicles: list[VehicleSpec] = dataclasses.field(default_factory=list)
    statics: list[StaticSpec] = dataclasses.field(default_factory=list)
    walkers: list[WalkerSpec] = dataclasses.field(default_factory=list)
    spawners: list[SpawnerSpec] = dataclasses.field(default_factory=list)
    triggers: list[Callable[[World], None]] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class _Track:
    agent_type: AgentType
    length: float
    width: float
    states: dict[int, tuple[float, float, float, float, float]] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class SimulationLog:
    """What the world recorded: ego states, agent tracks and light states per logged step."""

    ego: np.ndarray
    tracks: dict[int, _Track]
    lights: np.ndarray
    num_steps: int
    lane_changes: int


class World:
    """Simulates one scene and records it.

    Args:
        spec: The recipe's decisions.
        rng: Random source for spawners and per-vehicle randomness.
    """

    def __init__(self, spec: SceneSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self.t = -(HISTORY_STEPS + WARMUP_STEPS) * SIM_DT
        self.road = FastRoad(
            spec.design.network,
            np_random=np.random.RandomState(int(rng.integers(2**31))),
            neighbour_vehicles_connected_lanes=True,
        )
        self.control = TrafficControl(spec.roadmap, self._light_state)
        self.next_id = 1
        self.tracks: dict[int, _Track] = {}
        self.vehicles: dict[int, TrafficVehicle] = {}
        self.statics: dict[int, StaticSpec] = {}
        self.walkers: dict[int, WalkerSpec] = {}
        self._users: list[RoadUser] = []
        self._spawn_due = {
            id(sp): float(rng.exponential(1.0 / sp.rate)) + self.t for sp in spec.spawners if sp.rate > 0
        }
        self.ego = self._make_ego(spec.ego)
        for vehicle in spec.vehicles:
            self.add_vehicle(vehicle)
        for static in spec.statics:
            self._add_static(static)
        for walker in spec.walkers:
            self._new_track(AgentType.PEDESTRIAN, 0.6, 0.6)
            self.walkers[self.next_id - 1] = walker

    # -- construction -------------------------------------------------------------------

    def _light_state(self, group: int) -> LightState:
        return self.spec.plan.state(group, self.t) if self.spec.plan is not None else LightState.UNKNOWN

    def _new_track(self, agent_type: AgentType, length: float, width: float) -> int:
        track_id = self.next_id
        self.next_id += 1
        self.tracks[track_id] = _Track(agent_type, float(length), float(width))
        return track_id

    def _make_ego(self, spec: EgoSpec) -> Expert:
        p = spec.path.point_at(spec.s)
        q = spec.path.point_at(spec.s + 1.0)
        heading = float(np.arctan2(q[1] - p[1], q[0] - p[0]))
        state = np.zeros(11)
        state[[S.X, S.Y, S.HEADING, S.VX]] = p[0], p[1], heading, spec.speed
        expert = Expert(self.spec.roadmap, self.control, spec.path, state, spec.config)
        self.proxy = ProxyVehicle(self.road, expert.center, heading, spec.speed, EGO.length, EGO.width)
        self.road.vehicles.append(self.proxy)
        return expert

    def add_vehicle(self, spec: VehicleSpec) -> int:
        """Put a background vehicle on the road; returns its track id."""
        lane = self.road.network.get_lane(spec.lane)
        vehicle = TrafficVehicle(
            self.road,
            lane.position(spec.s, 0.0),
            lane.heading_at(spec.s),
            spec.speed,
            spec.params,
            self.control,
            length=spec.length,
            width=spec.width,
            enable_lane_change=spec.lane_changes,
        )
        vehicle.route = list(spec.route)
        vehicle.target_lane_index = spec.lane
        vehicle.lane_index = spec.lane
        vehicle.lane = lane
        vehicle.script = list(spec.script)
        vehicle.clock = lambda: self.t
        vehicle.users = lambda: self._users
        self.road.vehicles.append(vehicle)
        track_id = self._new_track(AgentType.VEHICLE, spec.length, spec.width)
        self.vehicles[track_id] = vehicle
        return track_id

    def _add_static(self, spec: StaticSpec) -> None:
        obstacle = HwObstacle(self.road, [spec.x, spec.y], spec.heading)
        obstacle.LENGTH, obstacle.WIDTH = spec.length, spec.width
        obstacle.collidable = False
        self.road.objects.append(obstacle)
        track_id = self._new_track(spec.agent_type, spec.length, spec.width)
        self.statics[track_id] = spec

    # -- simulation ---------------------------------------------------------------------

    def run(self) -> SimulationLog:
        """Simulate warm-up plus the logged horizon and return the log."""
        num_steps = HISTORY_STEPS + FUTURE_STEPS + 1
        ego_log = np.zeros((num_steps, 11))
        lights = []
        for k in range(WARMUP_STEPS + num_steps):
            step = k - WARMUP_STEPS
            if step >= 0:
                ego_log[step] = self.ego.state
                self._record(step)
                lights.append([int(s) for s in self.spec.plan.states_at(self.t)] if self.spec.plan else [])
            self._tick()
        light_array = np.array(lights, dtype=np.int8).T.reshape(
            len(self.spec.plan.groups) if self.spec.plan else 0, num_steps
        )
        return SimulationLog(
            np.round(ego_log, LOG_DECIMALS), self.tracks, light_array, num_steps, self.ego.lane_changes
        )

    def _tick(self) -> None:
        for trigger in self.spec.triggers:
            trigger(self)
        self._users = self._road_users()
        self.road.act()
        accel, steering_rate = self.ego.act(self._obstacles(), self._users)
        for vehicle in self.vehicles.values():
            a = vehicle.action["acceleration"]
            if vehicle.speed + a * SIM_DT < 0.0:  # highway-env would reverse: stop instead
                vehicle.action["acceleration"] = -vehicle.speed / SIM_DT
        self.road.step(SIM_DT)
        self.ego.step(accel, steering_rate)
        self.proxy.set_state(self.ego.center, self.ego.state[S.HEADING], self.ego.speed)
        self.t = round(self.t + SIM_DT, 10)
        self._despawn()
        self._spawn()

    def _record(self, step: int) -> None:
        for track_id, vehicle in self.vehicles.items():
            vx, vy = vehicle.velocity
            self.tracks[track_id].states[step] = (*vehicle.position, wrap_angle(vehicle.heading), vx, vy)
        for track_id, static in self.statics.items():
            self.tracks[track_id].states[step] = (static.x, static.y, wrap_angle(static.heading), 0.0, 0.0)
        for track_id, walker in self.walkers.items():
            self.tracks[track_id].states[step] = _walker_state(walker, self.t)

    def _road_users(self) -> list[RoadUser]:
        users = []
        for vehicle in self.vehicles.values():
            s = vehicle.lane.local_coordinates(vehicle.position)[0]
            users.append((vehicle, lane_id_of(vehicle.lane_index), s, vehicle.speed, vehicle.LENGTH))
        s_ego = self.ego.progress() + EGO.rear_axle_to_center
        lane_id, s_lane = self.ego.path.lane_position(s_ego)
        users.append((self.ego, lane_id, s_lane, self.ego.speed, EGO.length))
        return users

    def _obstacles(self) -> list[Obstacle]:
        obstacles = [Obstacle(*v.position, v.heading, *v.velocity, v.LENGTH, v.WIDTH) for v in self.vehicles.values()]
        obstacles += [Obstacle(s.x, s.y, s.heading, 0.0, 0.0, s.length, s.width) for s in self.statics.values()]
        for walker in self.walkers.values():
            x, y, h, vx, vy = _walker_state(walker, self.t)
            obstacles.append(Obstacle(x, y, h, vx, vy, 0.6, 0.6))
        return obstacles

    def _despawn(self) -> None:
        for track_id in list(self.vehicles):
            vehicle = self.vehicles[track_id]
            lane = vehicle.lane
            s = lane.local_coordinates(vehicle.position)[0]
            if not self.road.network.graph.get(vehicle.lane_index[1]) and s > lane.length - vehicle.LENGTH:
                self.road.vehicles.remove(vehicle)
                del self.vehicles[track_id]

    def _spawn(self) -> None:
        for spawner in self.spec.spawners:
            key = id(spawner)
            if key not in self._spawn_due or self.t < self._spawn_due[key]:
                continue
            self._spawn_due[key] = self.t + float(self.rng.exponential(1.0 / spawner.rate))
            spec = spawner.make(self.rng)
            if self._clear_at(spec.lane, spec.s, spec.speed):
                self.add_vehicle(spec)

    def _clear_at(self, lane: LaneIndex, s: float, speed: float) -> bool:
        hw_lane = self.road.network.get_lane(lane)
        for vehicle in self.road.vehicles:
            if (
                vehicle.lane_index == lane
                and abs(hw_lane.local_coordinates(vehicle.position)[0] - s) < 15.0 + 1.5 * speed
            ):
                return False
        return True


def _walker_state(walker: WalkerSpec, t: float) -> tuple[float, float, float, float, float]:
    delta = walker.end - walker.start
    length = float(np.linalg.norm(delta))
    direction = delta / length
    travelled = float(np.clip((t - walker.t_start) * walker.speed, 0.0, length))
    moving = 0.0 < (t - walker.t_start) * walker.speed < length
    x, y = walker.start + travelled * direction
    v = walker.speed if moving else 0.0
    return (
        float(x),
        float(y),
        float(wrap_angle(np.arctan2(direction[1], direction[0]))),
        v * direction[0],
        v * direction[1],
    )


def to_track_arrays(log: SimulationLog) -> dict[str, np.ndarray]:
    """Dense (num_agents, num_steps) arrays from the recorded tracks, rounded for storage."""
    ids = sorted(tid for tid, track in log.tracks.items() if track.states)
    n, t = len(ids), log.num_steps
    arrays = {name: np.zeros((n, t)) for name in ("x", "y", "heading", "vx", "vy")}
    valid = np.zeros((n, t), dtype=bool)
    for row, tid in enumerate(ids):
        for step, values in log.tracks[tid].states.items():
            valid[row, step] = True
            for name, value in zip(arrays, values, strict=True):
                arrays[name][row, step] = value
    rounded = {name: np.round(a, LOG_DECIMALS) for name, a in arrays.items()}
    rounded["heading"] = wrap_angle(rounded["heading"]) * valid
    rounded = {name: np.where(valid, a, 0.0) + 0.0 for name, a in rounded.items()}
    return {
        "ids": np.array(ids, dtype=np.int64),
        "agent_type": np.array([int(log.tracks[i].agent_type) for i in ids], dtype=np.int8),
        "length": np.array([log.tracks[i].length for i in ids], dtype=np.float64),
        "width": np.array([log.tracks[i].width for i in ids], dtype=np.float64),
        "valid": valid,
        **rounded,
    }
