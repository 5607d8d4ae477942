"""Driving commands from the route (never from the future drive).

A command is the turn of the next run of junction lanes on the route within 50 m ahead of the
ego (heading change over 0.5 rad: left or right), else straight; lane changes are straight.
"""

from __future__ import annotations

import functools

import numpy as np

from scenarios.geometry import wrap_angle
from scenarios.paths import ReferencePath
from scenarios.roadmap import RoadMap
from scenarios.scenario import Route
from scenarios.types import Command

TURN_THRESHOLD = 0.5  # rad of heading change through a junction that makes a turn command
COMMAND_LOOKAHEAD = 50.0  # m before a junction at which its command is given


@functools.lru_cache(maxsize=256)
def _route_path(roadmap: RoadMap, lane_ids: tuple[str, ...]):
    path = ReferencePath.from_lanes(roadmap, list(lane_ids))
    return path, maneuvers(roadmap, path)


def maneuvers(roadmap: RoadMap, path: ReferencePath) -> list[tuple[float, float, Command]]:
    """(start s, end s, command) of each run of junction lanes along a reference path."""
    result = []
    headings = path.headings
    spans = path.lane_spans()
    i = 0
    while i < len(spans):
        if not roadmap.lane(spans[i][0]).is_intersection:
            i += 1
            continue
        j = i
        while j + 1 < len(spans) and roadmap.lane(spans[j + 1][0]).is_intersection:
            j += 1
        s0, s1 = spans[i][1], spans[j][2]
        h0 = headings[int(np.searchsorted(path.s, s0))]
        h1 = headings[min(int(np.searchsorted(path.s, s1)), len(path.s) - 1)]
        turn = float(wrap_angle(h1 - h0))
        command = (
            Command.LEFT if turn > TURN_THRESHOLD else Command.RIGHT if turn < -TURN_THRESHOLD else Command.STRAIGHT
        )
        result.append((s0, s1, command))
        i = j + 1
    return result


def command_at(roadmap: RoadMap, route: Route, position: np.ndarray) -> Command:
    """The driving command for an ego whose rear axle is at ``position``."""
    path, found = _route_path(roadmap, tuple(route.lane_ids))
    s, _ = path.project(np.asarray(position, dtype=np.float64))
    for s0, s1, command in found:
        if s1 > s and s0 - s < COMMAND_LOOKAHEAD:
            return command
    return Command.STRAIGHT


def route_commands(roadmap: RoadMap, route: Route, ego_states: np.ndarray) -> np.ndarray:
    """(num_steps,) int8 command per logged ego state."""
    return np.array([int(command_at(roadmap, route, state[:2])) for state in ego_states], dtype=np.int8)
