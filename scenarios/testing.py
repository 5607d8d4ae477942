"""Builders of small hand-made scenes for tests in every package (no generator involved).

The straight world matches NAVSIM_SCORING.md's test world W: a roadblock x in [-50, 150],
y in [-1.75, 5.25] with an on-route lane A (y in [-1.75, 1.75]) and an off-route lane B
(y in [1.75, 5.25]), the centreline y = 0.
"""

from __future__ import annotations

import numpy as np

from scenarios.logs import EgoLog, Tracks, TrafficLights
from scenarios.roadmap import Lane, LaneShape, MapArea, RoadMap, StopLine
from scenarios.scenario import Route, Scenario, Stage2Variant, instruction_for
from scenarios.types import HISTORY_STEPS, SIM_DT, AgentType, AreaLayer, Command, ScenarioType


def straight_lane(lane_id: str, y: float, x0: float = -50.0, x1: float = 150.0, width: float = 3.5, **extra) -> Lane:
    """A straight lane along +x at lateral position ``y``."""
    centerline = np.array([[x0, y], [x1, y]], dtype=np.float64)
    fields = {
        "predecessors": (),
        "successors": (),
        "roadblock_id": lane_id.rsplit(">", 1)[0],
        "is_intersection": False,
        "light_group": -1,
        "yields_to": (),
        "speed_limit": 15.0,
    }
    fields.update(extra)
    return Lane(
        id=lane_id,
        centerline=centerline,
        left_boundary=centerline + [0.0, width / 2],
        right_boundary=centerline - [0.0, width / 2],
        width=width,
        shape=LaneShape("straight", (x0, y, x1, y)),
        **fields,
    )


def oncoming_lane(lane_id: str, y: float, width: float = 3.5) -> Lane:
    """A lane along -x at lateral position ``y`` (the off-route lane B of world W)."""
    centerline = np.array([[150.0, y], [-50.0, y]], dtype=np.float64)
    return Lane(
        id=lane_id,
        centerline=centerline,
        left_boundary=centerline - [0.0, width / 2],
        right_boundary=centerline + [0.0, width / 2],
        width=width,
        speed_limit=15.0,
        predecessors=(),
        successors=(),
        roadblock_id=lane_id.rsplit(">", 1)[0],
        is_intersection=False,
        light_group=-1,
        yields_to=(),
        shape=LaneShape("straight", (150.0, y, -50.0, y)),
    )


def world_w_map(*, with_light: bool = False) -> RoadMap:
    """NAVSIM's test world W (optionally with a signalised connector at x in [30, 40]).

    Lane A (``a>b>0``, on route) runs along +x; lane B (``b>a>0``, off route) is the oncoming
    lane. One drivable polygon R covers both.
    """
    lanes = [straight_lane("a>b>0", 0.0), oncoming_lane("b>a>0", 3.5)]
    areas = [
        MapArea(
            "R",
            AreaLayer.ROADBLOCK,
            np.array([[-50, -1.75], [150, -1.75], [150, 5.25], [-50, 5.25]], dtype=np.float64),
        )
    ]
    stop_lines = []
    if with_light:
        lanes = [
            straight_lane("a>b>0", 0.0, x1=30.0, successors=("b>c>0",)),
            straight_lane(
                "b>c>0",
                0.0,
                x0=30.0,
                x1=40.0,
                predecessors=("a>b>0",),
                successors=("c>d>0",),
                is_intersection=True,
                light_group=0,
            ),
            straight_lane("c>d>0", 0.0, x0=40.0, predecessors=("b>c>0",)),
            oncoming_lane("b>a>0", 3.5),
        ]
        stop_lines = [StopLine("stop0", 0, "a>b>0", np.array([[30.0, 1.75], [30.0, -1.75]]), 80.0)]
    return RoadMap(lanes=tuple(lanes), areas=tuple(areas), stop_lines=tuple(stop_lines))


def constant_speed_ego(
    num_steps: int, speed: float, x0: float = 0.0, y0: float = 0.0, current_index: int = HISTORY_STEPS
) -> EgoLog:
    """An ego driving along +x at constant ``speed``; x = x0 at ``current_index``."""
    t = (np.arange(num_steps) - current_index) * SIM_DT
    states = np.zeros((num_steps, 11), dtype=np.float64)
    states[:, 0] = x0 + speed * t
    states[:, 1] = y0
    states[:, 3] = speed
    return EgoLog(states=states, valid=np.ones(num_steps, dtype=bool))


def make_tracks(boxes: list[dict], num_steps: int) -> Tracks:
    """Tracks from dicts with keys x, y, heading, vx, vy (scalars or per-step arrays), length, width, type."""
    n = len(boxes)
    arrays = {k: np.zeros((n, num_steps), dtype=np.float64) for k in ("x", "y", "heading", "vx", "vy")}
    t = np.arange(num_steps) * SIM_DT
    for i, box in enumerate(boxes):
        vx, vy = box.get("vx", 0.0), box.get("vy", 0.0)
        arrays["x"][i] = box["x"] + (vx * t if np.isscalar(box["x"]) else 0.0)
        arrays["y"][i] = box["y"] + (vy * t if np.isscalar(box["y"]) else 0.0)
        arrays["heading"][i] = box.get("heading", 0.0)
        arrays["vx"][i], arrays["vy"][i] = vx, vy
    return Tracks(
        ids=np.arange(1, n + 1, dtype=np.int64),
        agent_type=np.array([int(b.get("type", AgentType.VEHICLE)) for b in boxes], dtype=np.int8),
        length=np.array([b.get("length", 4.0) for b in boxes], dtype=np.float64),
        width=np.array([b.get("width", 2.0) for b in boxes], dtype=np.float64),
        valid=np.ones((n, num_steps), dtype=bool),
        **arrays,
    )


def world_w_scenario(
    *,
    speed: float = 10.0,
    y0: float = 0.0,
    num_steps: int = 121,
    boxes: list[dict] | None = None,
    with_light: bool = False,
    light_state: int = 0,
    variants: int = 0,
) -> Scenario:
    """A complete, valid scenario in world W, for tests of every package."""
    ego = constant_speed_ego(num_steps, speed, y0=y0)
    lights = TrafficLights(np.zeros(0, dtype=np.int64), np.zeros((0, num_steps), dtype=np.int8))
    if with_light:
        lights = TrafficLights(np.array([0], dtype=np.int64), np.full((1, num_steps), light_state, dtype=np.int8))
    roadmap = world_w_map(with_light=with_light)
    lane_ids = ("a>b>0", "b>c>0", "c>d>0") if with_light else ("a>b>0",)
    route = Route(
        roadblock_ids=tuple(lane.rsplit(">", 1)[0] for lane in lane_ids),
        lane_ids=lane_ids,
        centerline=np.array([[-50.0, 0.0], [150.0, 0.0]]),
    )
    commands = np.full(num_steps, int(Command.STRAIGHT), dtype=np.int8)
    scenario_variants = tuple(
        Stage2Variant(
            f"world_w/s2-{k}", HISTORY_STEPS + 40, ego.states[HISTORY_STEPS + 40] + np.array([0, 0.2 * k] + [0.0] * 9)
        )
        for k in range(variants)
    )
    return Scenario(
        id="world_w",
        scenario_type=ScenarioType.FOLLOWING,
        family="hand_built",
        roadmap=roadmap,
        ego=ego,
        tracks=make_tracks(boxes or [], num_steps),
        lights=lights,
        route=route,
        commands=commands,
        instruction=instruction_for(Command.STRAIGHT),
        current_index=HISTORY_STEPS,
        seed=0,
        generator_version="hand",
        variants=scenario_variants,
    )
