"""Scenario recipes: for each scene type, a road family, traffic, events and the expert's task.

A recipe turns a random generator into a :class:`~scenarios.generation.world.SceneSpec` plus
the type-consistency check the finished scene must pass. Positions are chosen for the scene's
current time t = 0 and moved back by the 3 s of warm-up and history before simulation starts.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from scenarios.generation import roads
from scenarios.generation.expert import ExpertConfig, blended_path
from scenarios.generation.export import to_roadmap
from scenarios.generation.roads import LaneIndex, RoadDesign, _rotate
from scenarios.generation.signals import anchored, two_group_plan
from scenarios.generation.world import (
    WARMUP_STEPS,
    EgoSpec,
    SceneSpec,
    SpawnerSpec,
    StaticSpec,
    VehicleSpec,
    WalkerSpec,
    World,
)
from scenarios.hwenv import IdmParameters, lane_id_of
from scenarios.paths import ReferencePath
from scenarios.types import EGO, HISTORY_STEPS, SIM_DT, AgentType, ScenarioType

LEAD_IN = (HISTORY_STEPS + WARMUP_STEPS) * SIM_DT
"""Seconds simulated before the scene's current time."""


@dataclasses.dataclass
class Recipe:
    """A built scene plan.

    Attributes:
        spec: What to simulate.
        route_lanes: Lane ids of the navigation route.
        centerline: Route centreline (defaults to the route lanes' centrelines).
        check: Type-consistency test on the finished scene; returns a problem or None.
        tag: Free-form detail recorded in the generation report.
    """

    spec: SceneSpec
    route_lanes: list[str]
    centerline: np.ndarray | None = None
    check: Callable[[object, object], str | None] = lambda log, scenario: None
    tag: str = ""


# ---- shared pieces -----------------------------------------------------------------------


def driver(rng: np.random.Generator, speed_limit: float, *, calm: bool = False) -> IdmParameters:
    """Random IDM/MOBIL parameters around a speed limit."""
    return IdmParameters(
        target_speed=float(speed_limit * rng.uniform(0.85, 1.02)),
        time_headway=float(rng.uniform(1.2, 2.0) if not calm else rng.uniform(1.5, 2.2)),
        min_gap=float(rng.uniform(2.0, 3.5)),
        comfort_acc=float(rng.uniform(1.0, 2.0)),
        comfort_decel=float(rng.uniform(2.5, 3.5)),
        delta=float(rng.uniform(3.5, 4.5)),
        politeness=float(rng.uniform(0.0, 0.5)),
    )


def vehicle_size(rng: np.random.Generator) -> tuple[float, float]:
    """(length, width) of a car, van or truck."""
    kind = rng.uniform()
    if kind < 0.8:
        return float(rng.uniform(4.2, 5.0)), float(rng.uniform(1.75, 1.95))
    if kind < 0.93:
        return float(rng.uniform(5.2, 6.0)), float(rng.uniform(1.95, 2.1))
    return float(rng.uniform(8.0, 11.0)), float(rng.uniform(2.4, 2.55))


def expert(rng: np.random.Generator, desired: float) -> ExpertConfig:
    """A careful expert with a little variety in style."""
    idm = IdmParameters(
        target_speed=desired,
        time_headway=float(rng.uniform(1.4, 1.9)),
        min_gap=float(rng.uniform(2.5, 3.5)),
        comfort_acc=float(rng.uniform(1.2, 1.8)),
        comfort_decel=float(rng.uniform(2.5, 3.2)),
    )
    return ExpertConfig(idm=idm)


def ids(path: list[LaneIndex]) -> list[str]:
    """Our lane ids for a highway-env path."""
    return [lane_id_of(i) for i in path]


def path_from(design: RoadDesign, roadmap, lanes: list[LaneIndex], dead_end: bool = False) -> ReferencePath:
    """A reference path over highway-env lane indices."""
    return ReferencePath.from_lanes(roadmap, ids(lanes), dead_end)


def to_world(design: RoadDesign, point) -> np.ndarray:
    """Map a canonical design point to the world (the design's random placement)."""
    angle, offset = design.info["placement"]
    return _rotate(np.asarray(point, dtype=np.float64), angle) + offset


def lane_slots(
    length: float, rng: np.random.Generator, speed: float, density: float, start: float = 15.0
) -> list[float]:
    """Arc lengths for vehicles along a lane with IDM-compatible random gaps."""
    slots, s = [], start + float(rng.uniform(0.0, 20.0))
    while s < length - 15.0:
        slots.append(s)
        s += (12.0 + 1.6 * speed) * float(rng.uniform(1.0, 2.5)) / max(density, 0.1)
    return slots


def _segment_at(design: RoadDesign, path: list[LaneIndex], s: float) -> tuple[LaneIndex, float]:
    """The lane of ``path`` containing arc length ``s`` and the arc length within it."""
    for index in path:
        length = design.lane(index).length
        if s < length:
            return index, s
        s -= length
    return path[-1], design.lane(path[-1]).length - 1.0


def highway_route(path: list[LaneIndex], lane: LaneIndex) -> list[LaneIndex]:
    """A highway route from ``lane`` on: later roadblocks leave the lane choice free."""
    start = next(i for i, idx in enumerate(path) if idx[:2] == lane[:2])
    return [lane] + [(a, b, None) for a, b, _ in path[start + 1 :]]


# ---- highway scenes ----------------------------------------------------------------------


@dataclasses.dataclass
class HighwayScene:
    """The ego's lane, position, speed and style on a highway design."""

    design: RoadDesign
    roadmap: object
    lane: int
    path: list[LaneIndex]
    s_ego: float
    v_ego: float
    config: ExpertConfig
    speed_limit: float


def _highway_base(
    rng: np.random.Generator,
    *,
    curved_ok: bool = True,
    density: float = 1.0,
    keep_clear: tuple[float, float] = (-25.0, 40.0),
    lanes_min: int = 2,
) -> tuple[HighwayScene, list[VehicleSpec]]:
    while True:
        design = roads.curved_highway(rng) if curved_ok and rng.uniform() < 0.4 else roads.straight_highway(rng)
        if design.info["lanes"] >= lanes_min:
            break
    roadmap = to_roadmap(design)
    lanes = design.info["lanes"]
    limit = design.info["speed_limit"]
    lane = int(rng.integers(lanes))
    path = design.paths[f"lane{lane}"]
    v_ego = float(limit * rng.uniform(0.7, 0.92))
    s_ego = float(rng.uniform(140.0, 200.0))
    scene = HighwayScene(
        design, roadmap, lane, path, s_ego, v_ego, expert(rng, float(limit * rng.uniform(0.9, 1.0))), limit
    )
    vehicles = []
    total = sum(design.lane(i).length for i in path)
    for other in range(lanes):
        other_path = design.paths[f"lane{other}"]
        for s in lane_slots(total, rng, limit * 0.85, density):
            lo, hi = keep_clear if other == lane else (-12.0, 14.0)
            if lo < s - s_ego < hi or not -130.0 < s - s_ego < 480.0:  # far traffic never meets the ego
                continue
            index, s_lane = _segment_at(design, other_path, s)
            length, width = vehicle_size(rng)
            params = driver(rng, limit)
            vehicles.append(
                VehicleSpec(
                    index,
                    s_lane,
                    float(params.target_speed * rng.uniform(0.85, 1.0)),
                    params,
                    highway_route(other_path, index),
                    length,
                    width,
                )
            )
    return scene, vehicles


def _highway_spec(scene: HighwayScene, vehicles: list[VehicleSpec], **extra) -> SceneSpec:
    ego_path = path_from(scene.design, scene.roadmap, scene.path)
    ego = EgoSpec(ego_path, scene.s_ego, scene.v_ego, scene.config)
    return SceneSpec(design=scene.design, roadmap=scene.roadmap, plan=None, ego=ego, vehicles=vehicles, **extra)


def _lead(scene: HighwayScene, rng, gap: float, speed: float, *, script=None, lane_changes=False) -> VehicleSpec:
    length, width = vehicle_size(rng) if rng.uniform() < 0.7 else (4.6, 1.85)
    s = scene.s_ego + EGO.front_length + gap + length / 2
    index, s_lane = _segment_at(scene.design, scene.path, s)
    params = dataclasses.replace(driver(rng, scene.speed_limit), target_speed=speed)
    return VehicleSpec(
        index,
        s_lane,
        speed,
        params,
        highway_route(scene.path, index),
        length,
        width,
        script=script or [],
        lane_changes=lane_changes,
    )


def following(rng: np.random.Generator) -> Recipe:
    """The ego follows a lead vehicle whose speed varies."""
    scene, vehicles = _highway_base(rng)
    lead_speed = scene.v_ego * float(rng.uniform(0.75, 0.95))
    gap = scene.v_ego * float(rng.uniform(1.2, 2.0)) + 5.0
    t1 = float(rng.uniform(-1.0, 2.0))
    script = [(t1, t1 + float(rng.uniform(1.5, 3.0)), "accel", float(rng.uniform(-2.0, 1.0)))]
    t2 = float(rng.uniform(4.0, 7.0))
    script.append((t2, t2 + 2.0, "accel", float(rng.uniform(-1.5, 1.0))))
    vehicles.append(_lead(scene, rng, gap, lead_speed, script=script))
    spec = _highway_spec(scene, vehicles)
    return Recipe(spec, ids(scene.path), check=_leads_check(len(vehicles)), tag=scene.design.family)


def _leads_check(track_id: int):
    """The lead stays ahead of the ego, within 100 m, through the first stage."""

    def check(log, scenario) -> str | None:
        row = int(np.flatnonzero(scenario.tracks.ids == track_id)[0])
        i = scenario.current_index
        for k in range(i, i + 41):
            ego = scenario.ego.states[k]
            d = np.array([scenario.tracks.x[row, k] - ego[0], scenario.tracks.y[row, k] - ego[1]])
            ahead = d[0] * np.cos(ego[2]) + d[1] * np.sin(ego[2])
            if not scenario.tracks.valid[row, k] or not 0.0 < ahead < 100.0:
                return f"the lead vehicle is not 0-100 m ahead at step {k}"
        return None

    return check


def lane_change(rng: np.random.Generator) -> Recipe:
    """The ego leaves a slow lead for a faster neighbouring lane."""
    scene, vehicles = _highway_base(rng, density=0.8)
    lanes = scene.design.info["lanes"]
    side = scene.lane + 1 if scene.lane + 1 < lanes and (scene.lane == 0 or rng.uniform() < 0.6) else scene.lane - 1
    vehicles = [v for v in vehicles if not (v.lane[2] == side and -110.0 < _abs_s(scene, v) - scene.s_ego < 70.0)]
    lead_speed = scene.v_ego * float(rng.uniform(0.72, 0.85))
    vehicles.append(_lead(scene, rng, scene.v_ego * 1.6 + 4.0, lead_speed))
    target = path_from(scene.design, scene.roadmap, scene.design.paths[f"lane{side}"])
    t_request = float(rng.uniform(0.0, 1.5))
    spec = _highway_spec(scene, vehicles, triggers=[_at_time(t_request, lambda w: w.ego.request_lane_change(target))])
    return Recipe(
        spec, ids(scene.path), check=_lane_change_check(t_request), tag=f"{scene.design.family} {scene.lane}->{side}"
    )


def _abs_s(scene: HighwayScene, vehicle: VehicleSpec) -> float:
    total = 0.0
    for a, b, _ in scene.design.paths["lane0"]:
        if (a, b) == vehicle.lane[:2]:
            return total + vehicle.s
        total += scene.design.lane((a, b, 0)).length
    return total


def _at_time(t: float, action: Callable) -> Callable:
    done = []

    def trigger(world: World) -> None:
        if not done and world.t >= t - 1e-9:
            done.append(True)
            action(world)

    return trigger


def _lane_change_check(t_request: float):
    def check(log, scenario) -> str | None:
        if log.lane_changes < 1:
            return "the ego never changed lanes"
        lat = _lateral_travel(scenario, 60)
        return None if lat > 2.0 else f"lane change too small ({lat:.1f} m) within 6 s"

    return check


def _lateral_travel(scenario, steps: int) -> float:
    i = scenario.current_index
    start = scenario.ego.states[i, :3]
    end = scenario.ego.states[min(i + steps, scenario.num_steps - 1), :2]
    d = end - start[:2]
    return float(abs(-np.sin(start[2]) * d[0] + np.cos(start[2]) * d[1]))


def cut_in(rng: np.random.Generator) -> Recipe:
    """A vehicle from a neighbouring lane cuts in ahead of the ego."""
    scene, vehicles = _highway_base(rng, density=0.7, keep_clear=(-25.0, 80.0))
    lanes = scene.design.info["lanes"]
    side = scene.lane + 1 if scene.lane + 1 < lanes and (scene.lane == 0 or rng.uniform() < 0.5) else scene.lane - 1
    vehicles = [v for v in vehicles if not (v.lane[2] == side and -25.0 < _abs_s(scene, v) - scene.s_ego < 50.0)]
    t_cut = float(rng.uniform(0.5, 2.0))
    v_cut = scene.v_ego * float(rng.uniform(0.85, 1.0))
    gap_at_cut = float(rng.uniform(9.0, 18.0))
    length, width = vehicle_size(rng) if rng.uniform() < 0.6 else (4.6, 1.85)
    s_cut = scene.s_ego + EGO.front_length + gap_at_cut + length / 2 + (scene.v_ego - v_cut) * (t_cut + LEAD_IN)
    side_path = scene.design.paths[f"lane{side}"]
    index, s_lane = _segment_at(scene.design, side_path, s_cut)
    params = dataclasses.replace(driver(rng, scene.speed_limit), target_speed=v_cut)
    cutter = VehicleSpec(
        index,
        s_lane,
        v_cut,
        params,
        [index] + [(a, b, None) for a, b, _ in side_path[side_path.index(index) + 1 :]],
        length,
        width,
        script=[(t_cut, 60.0, "lane", scene.lane)],
        lane_changes=False,
    )
    vehicles.append(cutter)
    spec = _highway_spec(scene, vehicles)
    cutter_id = len(vehicles)  # vehicles get track ids 1.. in order
    return Recipe(
        spec,
        ids(scene.path),
        check=_cut_in_check(cutter_id, scene),
        tag=f"{scene.design.family} gap {gap_at_cut:.0f} m",
    )


def _cut_in_check(track_id: int, scene: HighwayScene):
    def check(log, scenario) -> str | None:
        row = int(np.flatnonzero(scenario.tracks.ids == track_id)[0])
        i = scenario.current_index
        path = ReferencePath.from_lanes(scenario.roadmap, ids(scene.path))
        for k in range(i, min(i + 50, scenario.num_steps)):
            if not scenario.tracks.valid[row, k]:
                continue
            _, lat = path.project(np.array([scenario.tracks.x[row, k], scenario.tracks.y[row, k]]))
            if abs(lat) < 1.0:
                return None
        return "the cut-in vehicle never entered the ego lane within 5 s"

    return check


def hard_brake_ahead(rng: np.random.Generator) -> Recipe:
    """The lead vehicle brakes hard."""
    scene, vehicles = _highway_base(rng)
    gap = scene.v_ego * float(rng.uniform(1.4, 2.1)) + 5.0
    t_brake = float(rng.uniform(0.5, 2.0))
    decel = -float(rng.uniform(4.5, 7.0))
    duration = float(rng.uniform(1.5, 3.0))
    vehicles.append(
        _lead(
            scene,
            rng,
            gap,
            scene.v_ego * float(rng.uniform(0.92, 1.0)),
            script=[(t_brake, t_brake + duration, "accel", decel)],
        )
    )
    lead_id = len(vehicles)
    spec = _highway_spec(scene, vehicles)
    return Recipe(spec, ids(scene.path), check=_braked_check(lead_id), tag=f"{decel:.1f} m/s2 for {duration:.1f} s")


def _braked_check(track_id: int):
    def check(log, scenario) -> str | None:
        row = int(np.flatnonzero(scenario.tracks.ids == track_id)[0])
        i = scenario.current_index
        speed = np.hypot(scenario.tracks.vx[row], scenario.tracks.vy[row])
        decel = np.diff(speed[i : i + 45]) / SIM_DT
        return None if decel.size and decel.min() < -4.0 else "the lead vehicle did not brake hard"

    return check


def stopped_obstacle(rng: np.random.Generator) -> Recipe:
    """A broken-down vehicle or road works block the ego lane ahead."""
    scene, vehicles = _highway_base(rng, density=0.6, keep_clear=(-25.0, 140.0), curved_ok=True)
    lanes = scene.design.info["lanes"]
    side = scene.lane + 1 if scene.lane + 1 < lanes and (scene.lane == 0 or rng.uniform() < 0.6) else scene.lane - 1
    distance = scene.v_ego * LEAD_IN + float(rng.uniform(55.0, 95.0))
    s_obs = scene.s_ego + EGO.front_length + distance
    index, s_lane = _segment_at(scene.design, scene.path, s_obs)
    lane = scene.design.lane(index)
    heading = float(lane.heading_at(s_lane))
    statics = []
    kind = rng.choice(["vehicle", "cones", "barrier"])
    if kind == "vehicle":
        x, y = lane.position(s_lane, float(rng.uniform(-0.3, 0.3)))
        statics.append(StaticSpec(float(x), float(y), heading, 4.7, 1.9, AgentType.VEHICLE))
    elif kind == "cones":
        for k, lat in enumerate((-1.0, 0.0, 1.0)):
            x, y = lane.position(s_lane + 2.0 * k, lat)
            statics.append(StaticSpec(float(x), float(y), heading, 0.5, 0.5, AgentType.STATIC))
    else:
        x, y = lane.position(s_lane, 0.0)
        statics.append(StaticSpec(float(x), float(y), heading + np.pi / 2, 0.8, 2.6, AgentType.STATIC))
    vehicles = [
        v for v in vehicles if not (v.lane[2] == side and -40.0 < _abs_s(scene, v) - scene.s_ego < distance + 40.0)
    ]
    target = path_from(scene.design, scene.roadmap, scene.design.paths[f"lane{side}"])
    spec = _highway_spec(scene, vehicles, statics=statics, triggers=[_when_close(s_obs, 75.0, target)])
    return Recipe(spec, ids(scene.path), tag=f"{kind} {distance:.0f} m ahead")


def _when_close(s_obstacle: float, distance: float, target: ReferencePath) -> Callable:
    done = []

    def trigger(world: World) -> None:
        if not done and s_obstacle - world.ego.progress() < distance:
            done.append(True)
            world.ego.request_lane_change(target)

    return trigger


def merge(rng: np.random.Generator) -> Recipe:
    """The ego merges from an on-ramp's acceleration lane into highway traffic."""
    design = roads.merge_highway(rng)
    roadmap = to_roadmap(design)
    limit = design.info["speed_limit"]
    ramp = design.paths["ramp"]
    main = design.paths["lane0"]
    ramp_path = path_from(design, roadmap, ramp, dead_end=True)
    main_path = path_from(design, roadmap, main)
    s_accel = design.lane(ramp[0]).length + design.lane(ramp[1]).length
    v_ego = float(rng.uniform(15.0, 20.0))
    s_ego = s_accel - v_ego * (LEAD_IN + float(rng.uniform(-0.5, 1.0))) - EGO.front_length
    vehicles = []
    for lane_no in range(design.info["lanes"]):
        path = design.paths[f"lane{lane_no}"]
        total = sum(design.lane(i).length for i in path)
        density = 1.0 if lane_no == 0 else 0.7
        for s in lane_slots(total, rng, limit * 0.85, density):
            index, s_lane = _segment_at(design, path, s)
            length, width = vehicle_size(rng)
            params = driver(rng, limit)
            vehicles.append(
                VehicleSpec(
                    index,
                    s_lane,
                    float(params.target_speed * rng.uniform(0.85, 1.0)),
                    params,
                    highway_route(path, index),
                    length,
                    width,
                )
            )
    config = expert(rng, float(limit * rng.uniform(0.85, 0.95)))
    spec = SceneSpec(
        design=design,
        roadmap=roadmap,
        plan=None,
        ego=EgoSpec(ramp_path, s_ego, v_ego, config),
        vehicles=vehicles,
        triggers=[_on_lane(lane_id_of(ramp[2]), main_path)],
    )
    mid = s_accel + design.info["accel_length"] * 0.5
    centerline = blended_path(ramp_path, main_path, mid - 25.0, 50.0).points
    route = ids(ramp) + ids(main[1:])
    return Recipe(spec, route, centerline=centerline, check=_merged_check, tag=f"{design.info['lanes']} lanes")


def _merged_check(log, scenario) -> str | None:
    return None if log.lane_changes >= 1 else "the ego never merged"


def _on_lane(lane_id: str, target: ReferencePath) -> Callable:
    done = []

    def trigger(world: World) -> None:
        ego = world.ego
        if not done and ego.path.lane_at(ego.progress() + EGO.front_length) == lane_id:
            done.append(True)
            ego.request_lane_change(target)

    return trigger


# ---- junction scenes ---------------------------------------------------------------------


def _junction_traffic(
    design: RoadDesign,
    rng,
    *,
    exclude_arm: int,
    moves: tuple[str, ...],
    density: float,
    arm_density: dict[int, float] | None = None,
) -> tuple[list[VehicleSpec], list[SpawnerSpec]]:
    """Vehicles queued or driving on every approach but the ego's, plus spawners at arm ends."""
    vehicles, spawners = [], []
    arm_density = arm_density or {}
    for k in design.info["arms"]:
        targets = [t for (a, t), move in design.info["moves"].items() if a == k and move in moves]
        if not targets:
            continue
        approach = (f"o{k}", f"i{k}", 0) if design.family != "roundabout" else (f"a{k}", f"n{k}", 0)
        lane = design.lane(approach)
        dens = arm_density.get(k, density)
        if k != exclude_arm:
            for s in lane_slots(lane.length - 10.0, rng, 10.0, dens, start=5.0):
                vehicles.append(_junction_vehicle(design, rng, k, targets, approach, s))
        rate = 0.12 * dens
        if rate > 0:
            spawners.append(
                SpawnerSpec(
                    approach,
                    rate,
                    lambda r, k=k, t=tuple(targets), a=approach: _junction_vehicle(design, r, k, list(t), a, 2.0),
                )
            )
    return vehicles, spawners


def _junction_vehicle(
    design: RoadDesign, rng, arm: int, targets: list[int], approach: LaneIndex, s: float
) -> VehicleSpec:
    target = int(targets[int(rng.integers(len(targets)))])
    params = driver(rng, roads.URBAN_SPEED, calm=True)
    length, width = vehicle_size(rng)
    if length > 7.0 and design.family == "roundabout":
        length, width = 5.5, 2.0
    return VehicleSpec(
        approach,
        s,
        float(rng.uniform(7.0, 11.0)),
        params,
        list(design.paths[f"{arm}>{target}"]),
        length,
        width,
        lane_changes=False,
    )


def _junction_ego(design: RoadDesign, roadmap, rng, arm: int, target: int, d_line: float, speed: float) -> EgoSpec:
    lanes = design.paths[f"{arm}>{target}"]
    path = path_from(design, roadmap, lanes)
    approach = design.lane(lanes[0]).length
    stop_back = next((approach - s for idx, s, _ in design.stop_lines if idx == lanes[0]), 1.0)
    s_ego = approach - stop_back - d_line - EGO.front_length - speed * LEAD_IN
    return EgoSpec(path, max(s_ego, 2.0), speed, expert(rng, roads.URBAN_SPEED * float(rng.uniform(0.85, 1.0))))


def _moves(design: RoadDesign, arm: int, move: str) -> list[int]:
    return [t for (a, t), m in design.info["moves"].items() if a == arm and m == move]


def _junction_recipe(
    design,
    roadmap,
    rng,
    arm,
    target,
    *,
    plan=None,
    moves=("straight", "right"),
    density=1.0,
    arm_density=None,
    d_line=(12.0, 35.0),
    walkers=(),
    tag="",
) -> Recipe:
    speed = float(rng.uniform(7.0, 11.0))
    ego = _junction_ego(design, roadmap, rng, arm, target, float(rng.uniform(*d_line)), speed)
    vehicles, spawners = _junction_traffic(
        design, rng, exclude_arm=arm, moves=moves, density=density, arm_density=arm_density
    )
    spec = SceneSpec(
        design=design, roadmap=roadmap, plan=plan, ego=ego, vehicles=vehicles, spawners=spawners, walkers=list(walkers)
    )
    route = ids(design.paths[f"{arm}>{target}"])
    return Recipe(spec, route, check=_enters_check(route[1]), tag=tag or design.family)


def _enters_check(connector: str):
    def check(log, scenario) -> str | None:
        lane = scenario.roadmap.lane(connector)
        import shapely

        poly = shapely.Polygon(lane.polygon_coords)
        i = scenario.current_index
        for k in range(i, scenario.num_steps):
            if poly.contains(shapely.Point(scenario.ego.states[k, :2])):
                return None
        return f"the ego never entered {connector}"

    return check


def _signal_plan(rng, ego_group: int, state: str):
    green = (float(rng.uniform(16.0, 24.0)), float(rng.uniform(16.0, 24.0)))
    plan = two_group_plan(green)
    if state == "green":
        phase = 0 if ego_group == 0 else 3
        elapsed = float(rng.uniform(0.0, green[ego_group] - 11.0))
        return anchored(plan, phase, elapsed)
    # red for the ego, turning green 1.5-5 s after t = 0 (the other group's yellow or all-red)
    remaining = float(rng.uniform(1.5, 5.0))
    yellow_phase, all_red_phase = (4, 5) if ego_group == 0 else (1, 2)
    if remaining <= 2.0:
        return anchored(plan, all_red_phase, 2.0 - remaining)
    return anchored(plan, yellow_phase, 6.0 - remaining)


def unprotected_left_turn(rng: np.random.Generator) -> Recipe:
    """The ego turns left across oncoming traffic (permissive green or a T-junction stem)."""
    if rng.uniform() < 0.65:
        design = roads.four_way(rng)
        roadmap = to_roadmap(design)
        arm = int(rng.integers(4))
        plan = _signal_plan(rng, arm % 2, "green")
        oncoming = (arm + 2) % 4
        return _junction_recipe(
            design,
            roadmap,
            rng,
            arm,
            _moves(design, arm, "left")[0],
            plan=plan,
            arm_density={oncoming: float(rng.uniform(0.3, 0.7))},
            density=0.6,
            tag="4-way permissive left",
        )
    design = roads.t_junction(rng)
    roadmap = to_roadmap(design)
    arm = int(rng.choice([3, 0]))
    return _junction_recipe(
        design,
        roadmap,
        rng,
        arm,
        _moves(design, arm, "left")[0],
        density=float(rng.uniform(0.3, 0.6)),
        moves=("straight", "right", "left"),
        tag=f"T-junction left from arm {arm}",
    )


def right_turn(rng: np.random.Generator) -> Recipe:
    """The ego turns right at a signalised 4-way or out of a T-junction stem."""
    if rng.uniform() < 0.55:
        design = roads.four_way(rng)
        roadmap = to_roadmap(design)
        arm = int(rng.integers(4))
        plan = _signal_plan(rng, arm % 2, "green" if rng.uniform() < 0.6 else "red")
        return _junction_recipe(
            design, roadmap, rng, arm, _moves(design, arm, "right")[0], plan=plan, tag="4-way right"
        )
    design = roads.t_junction(rng)
    roadmap = to_roadmap(design)
    arm = int(rng.choice([3, 2]))
    return _junction_recipe(
        design,
        roadmap,
        rng,
        arm,
        _moves(design, arm, "right")[0],
        density=float(rng.uniform(0.3, 0.7)),
        moves=("straight", "right", "left"),
        tag=f"T-junction right from arm {arm}",
    )


def crossing(rng: np.random.Generator) -> Recipe:
    """The ego goes straight through a signalised junction with pedestrians on the crosswalks."""
    design = roads.four_way(rng, crosswalks=True)
    roadmap = to_roadmap(design)
    arm = int(rng.integers(4))
    state = "red" if rng.uniform() < 0.65 else "green"
    plan = _signal_plan(rng, arm % 2, state)
    walkers = _crosswalk_walkers(design, plan, rng, arm)
    return _junction_recipe(
        design,
        roadmap,
        rng,
        arm,
        (arm + 2) % 4,
        plan=plan,
        moves=("straight",),
        walkers=walkers,
        d_line=(15.0, 40.0),
        tag=f"crossing on {state}",
    )


def _crosswalk_walkers(design: RoadDesign, plan, rng, ego_arm: int) -> list[WalkerSpec]:
    """Pedestrians crossing each arm while that arm's traffic has red, done before its green."""
    d, w = design.info["D"], design.info["width"]
    walkers = []
    for k in design.info["arms"]:
        group = k % 2
        red = [t / 10.0 for t in range(-400, 100) if plan.state(group, t / 10.0).name == "RED"]
        if not red:
            continue
        starts = _red_windows(red)
        for t_red, t_green in starts:
            walk_time = t_green - t_red - 2.5
            for _ in range(int(rng.integers(0, 3)) + (1 if k == ego_arm else 0)):
                speed = float(rng.uniform(1.1, 1.6))
                length = 2 * w + 3.0
                if walk_time < length / speed + 1.0:
                    continue
                t_start = t_red + 1.0 + float(rng.uniform(0.0, walk_time - length / speed - 0.5))
                x = d + float(rng.uniform(1.6, 3.9))
                a, b = np.array([x, -w - 1.5]), np.array([x, w + 1.5])
                if rng.uniform() < 0.5:
                    a, b = b, a
                rot = k * np.pi / 2
                walkers.append(
                    WalkerSpec(to_world(design, _rotate(a, rot)), to_world(design, _rotate(b, rot)), speed, t_start)
                )
    return walkers


def _red_windows(red_times: list[float]) -> list[tuple[float, float]]:
    windows, start, prev = [], red_times[0], red_times[0]
    for t in red_times[1:]:
        if t - prev > 0.15:
            windows.append((start, prev + 0.1))
            start = t
        prev = t
    windows.append((start, prev + 0.1))
    return [(a, b) for a, b in windows if b - a > 8.0]


def roundabout(rng: np.random.Generator) -> Recipe:
    """The ego enters a roundabout, yields to circulating traffic and takes an exit."""
    design = roads.roundabout(rng)
    roadmap = to_roadmap(design)
    arm = int(rng.integers(4))
    exit_number = int(rng.integers(1, 4))
    target = (arm + exit_number) % 4
    design.info["moves"] = {(k, (k + n) % 4): "straight" for k in range(4) for n in (1, 2, 3)}
    speed = float(rng.uniform(7.0, 10.0))
    lanes = design.paths[f"{arm}>{target}"]
    path = path_from(design, roadmap, lanes)
    s_ego = design.lane(lanes[0]).length - float(rng.uniform(10.0, 30.0)) - EGO.front_length - speed * LEAD_IN
    ego = EgoSpec(path, max(s_ego, 2.0), speed, expert(rng, roads.URBAN_SPEED * 0.9))
    vehicles, spawners = _junction_traffic(
        design, rng, exclude_arm=arm, moves=("straight",), density=float(rng.uniform(0.3, 0.7))
    )
    spec = SceneSpec(design=design, roadmap=roadmap, plan=None, ego=ego, vehicles=vehicles, spawners=spawners)
    route = ids(lanes)
    return Recipe(spec, route, check=_enters_check(route[1]), tag=f"exit {exit_number}")


RECIPES: dict[ScenarioType, Callable[[np.random.Generator], Recipe]] = {
    ScenarioType.FOLLOWING: following,
    ScenarioType.LANE_CHANGE: lane_change,
    ScenarioType.MERGE: merge,
    ScenarioType.CUT_IN: cut_in,
    ScenarioType.HARD_BRAKE_AHEAD: hard_brake_ahead,
    ScenarioType.STOPPED_OBSTACLE: stopped_obstacle,
    ScenarioType.UNPROTECTED_LEFT_TURN: unprotected_left_turn,
    ScenarioType.RIGHT_TURN: right_turn,
    ScenarioType.CROSSING: crossing,
    ScenarioType.ROUNDABOUT: roundabout,
}
