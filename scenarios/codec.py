"""Conversion between the data model and JSON-able dicts (the I/O edge).

Floats are written as Python floats, whose JSON text round-trips float64 exactly. Decoding
raises :class:`~scenarios.validation.ValidationError` naming the missing or malformed field.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from scenarios.logs import TRACK_STATE_FIELDS, EgoLog, Tracks, TrafficLights
from scenarios.roadmap import Crosswalk, Lane, LaneShape, MapArea, RoadLine, RoadMap, StopLine, Walkway
from scenarios.scenario import Route, Stage2Variant, WalkTask
from scenarios.types import AreaLayer
from scenarios.validation import ValidationError, describe


def require(data: Mapping[str, Any], key: str, field: str) -> Any:
    """Return ``data[key]`` or raise a :class:`ValidationError` naming ``field``."""
    # a dict (what JSON decodes to) skips the ABC check: decoding a scene asks some 2,000 times
    if type(data) is not dict and not isinstance(data, Mapping):
        raise ValidationError(field.rsplit(".", 1)[0], "an object", describe(data))
    if key not in data:
        raise ValidationError(f"{field}", "a value", "the field is missing")
    return data[key]


def as_array(value: Any, dtype: type, field: str, shape: tuple[int | None, ...] | None = None) -> np.ndarray:
    """Convert nested lists to an array of ``dtype`` or raise naming ``field``."""
    if dtype is np.float64 and _has_non_number(value):
        raise ValidationError(field, "numbers", describe(value))
    try:
        array = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ValidationError(field, f"an array of {np.dtype(dtype)}", f"{describe(value)} ({err})") from None
    if shape is not None and len(shape) == 2 and array.size == 0:
        array = array.reshape((0, shape[1] or 0))
    return array


_PLAIN_NUMBERS = frozenset({int, float})


def _has_non_number(value: Any) -> bool:
    """Whether nested lists hold anything but numbers (a bool is not one).

    A list of plain ``int`` and ``float`` (what JSON decodes to) is answered from its set of
    element types, in C: decoding a scene checks some 20,000 such lists, and the element-wise
    check was a third of the time it takes to read one. Any other list is checked element by
    element (a number type's subclass, such as ``numpy.float64``, is a number).
    """
    if isinstance(value, list):
        if set(map(type, value)) <= _PLAIN_NUMBERS:
            return False
        return any(_has_non_number(v) for v in value)
    return isinstance(value, bool) or not isinstance(value, int | float)


def _floats(array: np.ndarray) -> list:
    return np.asarray(array, dtype=np.float64).tolist()


# ---- map ----------------------------------------------------------------------------------


def lane_to_dict(lane: Lane) -> dict[str, Any]:
    """Encode a lane."""
    return {
        "id": lane.id,
        "centerline": _floats(lane.centerline),
        "left_boundary": _floats(lane.left_boundary),
        "right_boundary": _floats(lane.right_boundary),
        "width": float(lane.width),
        "speed_limit": float(lane.speed_limit),
        "predecessors": list(lane.predecessors),
        "successors": list(lane.successors),
        "roadblock_id": lane.roadblock_id,
        "is_intersection": lane.is_intersection,
        "light_group": lane.light_group,
        "yields_to": list(lane.yields_to),
        "shape": {"kind": lane.shape.kind, "params": [float(p) for p in lane.shape.params]},
    }


def lane_from_dict(data: Mapping[str, Any], field: str = "lane") -> Lane:
    """Decode a lane."""
    shape = require(data, "shape", f"{field}.shape")
    return Lane(
        id=require(data, "id", f"{field}.id"),
        centerline=as_array(require(data, "centerline", f"{field}.centerline"), np.float64, f"{field}.centerline"),
        left_boundary=as_array(
            require(data, "left_boundary", f"{field}.left_boundary"), np.float64, f"{field}.left_boundary"
        ),
        right_boundary=as_array(
            require(data, "right_boundary", f"{field}.right_boundary"), np.float64, f"{field}.right_boundary"
        ),
        width=require(data, "width", f"{field}.width"),
        speed_limit=require(data, "speed_limit", f"{field}.speed_limit"),
        predecessors=tuple(require(data, "predecessors", f"{field}.predecessors")),
        successors=tuple(require(data, "successors", f"{field}.successors")),
        roadblock_id=require(data, "roadblock_id", f"{field}.roadblock_id"),
        is_intersection=require(data, "is_intersection", f"{field}.is_intersection"),
        light_group=require(data, "light_group", f"{field}.light_group"),
        yields_to=tuple(require(data, "yields_to", f"{field}.yields_to")),
        shape=LaneShape(
            kind=require(shape, "kind", f"{field}.shape.kind"),
            params=tuple(require(shape, "params", f"{field}.shape.params")),
        ),
    )


def roadmap_to_dict(roadmap: RoadMap) -> dict[str, Any]:
    """Encode a road map."""
    return {
        "lanes": [lane_to_dict(lane) for lane in roadmap.lanes],
        "areas": [{"id": a.id, "layer": a.layer.value, "polygon": _floats(a.polygon)} for a in roadmap.areas],
        "stop_lines": [
            {
                "id": s.id,
                "light_group": s.light_group,
                "lane_id": s.lane_id,
                "points": _floats(s.points),
                "s": float(s.s),
            }
            for s in roadmap.stop_lines
        ],
        "crosswalks": [{"id": c.id, "polygon": _floats(c.polygon)} for c in roadmap.crosswalks],
    } | _imported_layers(roadmap)


def _imported_layers(roadmap: RoadMap) -> dict[str, Any]:
    """Walkways and road lines, written only when present (synthetic maps keep their bytes)."""
    out: dict[str, Any] = {}
    if roadmap.walkways:
        out["walkways"] = [{"id": w.id, "polygon": _floats(w.polygon)} for w in roadmap.walkways]
    if roadmap.road_lines:
        out["road_lines"] = [{"id": r.id, "kind": r.kind, "points": _floats(r.points)} for r in roadmap.road_lines]
    return out


def _walkways_from(data: Mapping[str, Any], field: str) -> tuple[Walkway, ...]:
    return tuple(
        Walkway(
            id=require(d, "id", f"{field}.walkways[{i}].id"),
            polygon=as_array(
                require(d, "polygon", f"{field}.walkways[{i}].polygon"), np.float64, f"{field}.walkways[{i}].polygon"
            ),
        )
        for i, d in enumerate(data.get("walkways", ()))
    )


def _road_lines_from(data: Mapping[str, Any], field: str) -> tuple[RoadLine, ...]:
    return tuple(
        RoadLine(
            id=require(d, "id", f"{field}.road_lines[{i}].id"),
            kind=require(d, "kind", f"{field}.road_lines[{i}].kind"),
            points=as_array(
                require(d, "points", f"{field}.road_lines[{i}].points"), np.float64, f"{field}.road_lines[{i}].points"
            ),
        )
        for i, d in enumerate(data.get("road_lines", ()))
    )


def roadmap_from_dict(data: Mapping[str, Any], field: str = "map") -> RoadMap:
    """Decode a road map."""
    lanes = tuple(
        lane_from_dict(d, f"{field}.lanes[{i}]") for i, d in enumerate(require(data, "lanes", f"{field}.lanes"))
    )
    areas = []
    for i, d in enumerate(require(data, "areas", f"{field}.areas")):
        f = f"{field}.areas[{i}]"
        layer = require(d, "layer", f"{f}.layer")
        if layer not in {a.value for a in AreaLayer}:
            raise ValidationError(f"{f}.layer", f"one of {[a.value for a in AreaLayer]}", describe(layer))
        areas.append(
            MapArea(
                require(d, "id", f"{f}.id"),
                AreaLayer(layer),
                as_array(require(d, "polygon", f"{f}.polygon"), np.float64, f"{f}.polygon"),
            )
        )
    stop_lines = tuple(
        StopLine(
            id=require(d, "id", f"{field}.stop_lines[{i}].id"),
            light_group=require(d, "light_group", f"{field}.stop_lines[{i}].light_group"),
            lane_id=require(d, "lane_id", f"{field}.stop_lines[{i}].lane_id"),
            points=as_array(
                require(d, "points", f"{field}.stop_lines[{i}].points"), np.float64, f"{field}.stop_lines[{i}].points"
            ),
            s=require(d, "s", f"{field}.stop_lines[{i}].s"),
        )
        for i, d in enumerate(require(data, "stop_lines", f"{field}.stop_lines"))
    )
    crosswalks = tuple(
        Crosswalk(
            id=require(d, "id", f"{field}.crosswalks[{i}].id"),
            polygon=as_array(
                require(d, "polygon", f"{field}.crosswalks[{i}].polygon"),
                np.float64,
                f"{field}.crosswalks[{i}].polygon",
            ),
        )
        for i, d in enumerate(require(data, "crosswalks", f"{field}.crosswalks"))
    )
    return RoadMap(
        lanes=lanes,
        areas=tuple(areas),
        stop_lines=stop_lines,
        crosswalks=crosswalks,
        walkways=_walkways_from(data, field),
        road_lines=_road_lines_from(data, field),
    )


# ---- route, variants, agents --------------------------------------------------------------


def route_to_dict(route: Route) -> dict[str, Any]:
    """Encode a route."""
    return {
        "roadblock_ids": list(route.roadblock_ids),
        "lane_ids": list(route.lane_ids),
        "centerline": _floats(route.centerline),
    }


def route_from_dict(data: Mapping[str, Any], field: str = "route") -> Route:
    """Decode a route."""
    return Route(
        roadblock_ids=tuple(require(data, "roadblock_ids", f"{field}.roadblock_ids")),
        lane_ids=tuple(require(data, "lane_ids", f"{field}.lane_ids")),
        centerline=as_array(require(data, "centerline", f"{field}.centerline"), np.float64, f"{field}.centerline"),
    )


def walk_to_dict(walk: WalkTask) -> dict[str, Any]:
    """Encode a walking task."""
    return {"target": _floats(walk.target)}


def walk_from_dict(data: Mapping[str, Any], field: str = "walk") -> WalkTask:
    """Decode a walking task."""
    return WalkTask(target=as_array(require(data, "target", f"{field}.target"), np.float64, f"{field}.target", (2,)))


def variant_to_dict(variant: Stage2Variant) -> dict[str, Any]:
    """Encode a stage-2 variant."""
    return {"id": variant.id, "start_index": variant.start_index, "ego_state": _floats(variant.ego_state)}


def variant_from_dict(data: Mapping[str, Any], field: str = "variant") -> Stage2Variant:
    """Decode a stage-2 variant."""
    return Stage2Variant(
        id=require(data, "id", f"{field}.id"),
        start_index=require(data, "start_index", f"{field}.start_index"),
        ego_state=as_array(require(data, "ego_state", f"{field}.ego_state"), np.float64, f"{field}.ego_state"),
    )


def agents_to_dict(tracks: Tracks) -> dict[str, Any]:
    """Encode the static part of the tracks (ids, types, sizes)."""
    return {
        "ids": tracks.ids.tolist(),
        "agent_type": tracks.agent_type.tolist(),
        "length": _floats(tracks.length),
        "width": _floats(tracks.width),
    }


def track_step_to_dict(tracks: Tracks, step: int) -> dict[str, Any]:
    """Encode the valid agents' states at one step."""
    valid = tracks.valid[:, step]
    return {
        "step": step,
        "ids": tracks.ids[valid].tolist(),
        **{name: _floats(getattr(tracks, name)[valid, step]) for name in TRACK_STATE_FIELDS},
    }


def tracks_from_dicts(agents: Mapping[str, Any], steps: list[Mapping[str, Any]], num_steps: int) -> Tracks:
    """Rebuild :class:`Tracks` from the agents message and the per-step messages.

    Each step's columns are checked as they come and gathered; each field becomes one array at
    the end (one conversion and one scatter per field rather than per step and field: a scene's
    tracks were a fifth of reading it).
    """
    ids = as_array(require(agents, "ids", "agents.ids"), np.int64, "agents.ids")
    index = {int(agent_id): i for i, agent_id in enumerate(ids)}
    rows: list[int] = []
    columns: list[int] = []
    gathered: dict[str, list[float]] = {name: [] for name in TRACK_STATE_FIELDS}
    for message in steps:
        step = require(message, "step", "tracks.step")
        field = f"tracks[step {step}]"
        if not isinstance(step, int) or not 0 <= step < num_steps:
            raise ValidationError(f"{field}.step", f"an integer in [0, {num_steps})", describe(step))
        step_ids = require(message, "ids", f"{field}.ids")
        try:
            step_rows = [index[agent_id] for agent_id in step_ids]
        except KeyError as err:  # the first id not listed
            raise ValidationError(f"{field}.ids", "ids listed in /scenario/agents", repr(err.args[0])) from None
        for name, values in gathered.items():
            values.extend(_column(require(message, name, f"{field}.{name}"), len(step_rows), f"{field}.{name}"))
        rows += step_rows
        columns += [step] * len(step_rows)
    shape = (ids.shape[0], num_steps)
    valid = np.zeros(shape, dtype=bool)
    valid[rows, columns] = True
    arrays = {name: np.zeros(shape, dtype=np.float64) for name in TRACK_STATE_FIELDS}
    for name, values in gathered.items():
        arrays[name][rows, columns] = np.array(values, dtype=np.float64)
    return Tracks(
        ids=ids,
        agent_type=as_array(require(agents, "agent_type", "agents.agent_type"), np.int8, "agents.agent_type"),
        length=as_array(require(agents, "length", "agents.length"), np.float64, "agents.length"),
        width=as_array(require(agents, "width", "agents.width"), np.float64, "agents.width"),
        valid=valid,
        **arrays,
    )


def _column(values: Any, count: int, field: str) -> list:
    """A step's column of ``count`` numbers, as decoded, or raise naming ``field``.

    A list of that many plain numbers (what JSON decodes to) is taken as it is; anything else is
    converted and checked by :func:`as_array`, which names what is wrong.
    """
    if isinstance(values, list) and len(values) == count and set(map(type, values)) <= _PLAIN_NUMBERS:
        return values
    column = as_array(values, np.float64, field)
    if column.shape != (count,):
        raise ValidationError(field, f"{count} values (one per id)", f"shape {column.shape}")
    return column.tolist()


def ego_from_dicts(steps: list[Mapping[str, Any]], num_steps: int) -> tuple[EgoLog, np.ndarray]:
    """Rebuild the :class:`EgoLog` and the command array from per-step ego messages."""
    states = np.zeros((num_steps, 11), dtype=np.float64)
    valid = np.zeros(num_steps, dtype=bool)
    commands = np.zeros(num_steps, dtype=np.int8)
    seen = np.zeros(num_steps, dtype=bool)
    for message in steps:
        step = require(message, "step", "ego.step")
        if not isinstance(step, int) or not 0 <= step < num_steps:
            raise ValidationError("ego.step", f"an integer in [0, {num_steps})", describe(step))
        field = f"ego[step {step}]"
        state = as_array(require(message, "state", f"{field}.state"), np.float64, f"{field}.state")
        if state.shape != (11,):
            raise ValidationError(f"{field}.state", "11 numbers", f"shape {state.shape}")
        states[step] = state
        valid[step] = _require_bool(message, "valid", f"{field}.valid")
        commands[step] = _require_int(message, "command", f"{field}.command")
        seen[step] = True
    if not np.all(seen):
        missing = int(np.flatnonzero(~seen)[0])
        raise ValidationError("ego", f"one message per step for {num_steps} steps", f"step {missing} missing")
    return EgoLog(states=states, valid=valid), commands


def lights_from_dicts(steps: list[Mapping[str, Any]], num_steps: int) -> TrafficLights:
    """Rebuild :class:`TrafficLights` from per-step light messages."""
    group_ids: np.ndarray | None = None
    states: np.ndarray | None = None
    for message in steps:
        step = require(message, "step", "lights.step")
        if not isinstance(step, int) or not 0 <= step < num_steps:
            raise ValidationError("lights.step", f"an integer in [0, {num_steps})", describe(step))
        field = f"lights[step {step}]"
        ids = as_array(require(message, "group_ids", f"{field}.group_ids"), np.int64, f"{field}.group_ids")
        if group_ids is None:
            group_ids = ids
            states = np.full((ids.shape[0], num_steps), 3, dtype=np.int8)
        elif not np.array_equal(ids, group_ids):
            raise ValidationError(
                f"{field}.group_ids", f"the same groups every step {group_ids.tolist()}", repr(ids.tolist())
            )
        values = as_array(require(message, "states", f"{field}.states"), np.int8, f"{field}.states")
        if values.shape != ids.shape:
            raise ValidationError(f"{field}.states", f"{ids.shape[0]} states", f"shape {values.shape}")
        states[:, step] = values
    if group_ids is None:
        return TrafficLights(group_ids=np.zeros(0, dtype=np.int64), states=np.zeros((0, num_steps), dtype=np.int8))
    return TrafficLights(group_ids=group_ids, states=states)


def _require_bool(data: Mapping[str, Any], key: str, field: str) -> bool:
    value = require(data, key, field)
    if not isinstance(value, bool):
        raise ValidationError(field, "true or false", describe(value))
    return value


def _require_int(data: Mapping[str, Any], key: str, field: str) -> int:
    value = require(data, key, field)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValidationError(field, "an integer", describe(value))
    return value
