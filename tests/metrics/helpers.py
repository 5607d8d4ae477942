"""Hand-built worlds and states for metric tests (NAVSIM_SCORING.md section 7's world W)."""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely

from metrics.ego_area import compute_ego_area
from metrics.registry import MetricInput
from metrics.world import LayerView, MapLayers, ScoringWorld, map_layers, route_view
from scenarios.logs import Tracks
from scenarios.scenario import Route
from scenarios.testing import world_w_map
from scenarios.types import AgentType

T = 41


def ego_states(v: float = 10.0, x0: float = 0.0, y0=0.0, steps: int = T) -> np.ndarray:
    """(1, T, 11) heading 0, constant speed v, rear axle at (x0 + v t, y0); y0 may be per step."""
    t = np.arange(steps) * 0.1
    states = np.zeros((1, steps, 11))
    states[0, :, 0] = x0 + v * t
    states[0, :, 1] = y0
    states[0, :, 3] = v
    return states


def layers_w(
    *, with_light: bool = False, intersection: tuple[float, float] | None = None
) -> tuple[MapLayers, LayerView]:
    """World W's layers and one view of it (optionally with an intersection area over x0 .. x1)."""
    roadmap = world_w_map(with_light=with_light)
    lane_ids = ("a>b>0", "b>c>0", "c>d>0") if with_light else ("a>b>0",)
    route = Route(tuple(i.rsplit(">", 1)[0] for i in lane_ids), lane_ids, np.array([[-50.0, 0.0], [150.0, 0.0]]))
    layers, view = map_layers(roadmap, route), route_view(roadmap, route)
    if intersection is not None:
        x0, x1 = intersection
        box = shapely.box(x0, -1.75, x1, 5.25)
        layers = dataclasses.replace(
            layers,
            drivable=np.array([*layers.drivable, box], dtype=object),
            intersections=np.array([box], dtype=object),
        )
        view = dataclasses.replace(
            view,
            drivable_active=np.ones((1, len(layers.drivable)), dtype=bool),
            intersection_active=np.ones((1, 1), dtype=bool),
        )
    return layers, view


def frames_of(boxes: list[dict], num_frames: int = 50) -> Tracks:
    n = len(boxes)
    t = np.arange(num_frames) * 0.1
    arrays = {k: np.zeros((n, num_frames)) for k in ("x", "y", "heading", "vx", "vy")}
    for i, b in enumerate(boxes):
        arrays["x"][i] = b["x"] + b.get("vx", 0.0) * t
        arrays["y"][i] = b["y"] + b.get("vy", 0.0) * t
        arrays["vx"][i], arrays["vy"][i] = b.get("vx", 0.0), b.get("vy", 0.0)
    return Tracks(
        ids=np.arange(1, n + 1, dtype=np.int64),
        agent_type=np.array([int(b.get("type", AgentType.VEHICLE)) for b in boxes], dtype=np.int8),
        length=np.array([b.get("length", 4.0) for b in boxes]),
        width=np.array([b.get("width", 2.0) for b in boxes]),
        valid=np.ones((n, num_frames), dtype=bool),
        **arrays,
    )


def world(
    layers: tuple[MapLayers, LayerView], boxes: list[dict] | None = None, red: np.ndarray | None = None, history=None
) -> ScoringWorld:
    frames = frames_of(boxes or [])
    map_, view = layers
    if red is None:
        red = np.zeros((frames.num_steps, len(map_.signalled)), dtype=bool)
    return ScoringWorld.single(map_, view, frames, red, history)


def inputs(states: np.ndarray, w: ScoringWorld, results=None) -> MetricInput:
    return MetricInput(states, w, compute_ego_area(states, w), results or {})
