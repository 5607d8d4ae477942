"""Scenario logs as MCAP files.

One file per scene. JSON-schema channels carry the data model; Foxglove channels (``/map``,
``/scene``, ``/tf``, ``/tf/scene``) make the log itself viewable in Foxglove or Lichtblick:

=====================  ===========================  ============================================
topic                  schema                       content
=====================  ===========================  ============================================
/scenario/header       metis_eval.ScenarioHeader    ids, tags, route, instruction, walk task (once)
/scenario/map          metis_eval.RoadMap           lanes, areas, stop lines, crosswalks (once)
/scenario/agents       metis_eval.Agents            track ids, types, sizes (once)
/scenario/variants     metis_eval.Stage2Variants    synthetic stage-2 starts (once)
/scenario/ego          metis_eval.EgoState          rear-axle state and command (every step)
/scenario/tracks       metis_eval.TrackStates       valid agents' states (every step)
/scenario/lights       metis_eval.LightStates       light-group states (every step)
/map                   foxglove.SceneUpdate         lanes and areas (once, persistent)
/scene                 foxglove.SceneUpdate         ego (a walker and its target), agents, lights (every step)
/tf                    foxglove.FrameTransform      world -> ego (every step with a valid ego)
/tf/scene              foxglove.FrameTransform      scene -> world (once, at log time 0)
=====================  ===========================  ============================================

Foxglove entities are drawn in the ``scene`` frame (origin: the ego's logged position at t0, axes
as ``world``), the root of the frame tree, so a viewer opens on the scene rather than on the map's
origin hundreds of metres away; the JSON channels keep world coordinates. This is the frame
rollout recordings draw in, so a recording and its scene line up. A walking scene's ego is drawn
as a person (:data:`scenarios.foxglove.WALKER_SIZE_M`) with a marker on its target.

Channels are declared when their first message is written, and the data section's CRC is
written (:func:`scenarios.mcap_util.new_writer`). None of that is read back: the Foxglove
channels are presentation, so ``FORMAT_VERSION`` stays and files of every layout read the same.

Writing is deterministic: the same scenario gives the same bytes.
"""

from __future__ import annotations

import io
import json
import os
import weakref
from collections import defaultdict
from pathlib import Path
from typing import Any

import orjson
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from scenarios import codec
from scenarios import foxglove as fox
from scenarios.mcap_util import (
    LazyChannels,
    McapFileError,
    RawMessage,
    json_bytes,
    json_schema,
    new_writer,
    read_all_strict,
)
from scenarios.scenario import Scenario
from scenarios.types import SIM_DT, ScenarioType, SceneKind
from scenarios.validation import ValidationError

FORMAT = "metis-eval/scenario"
FORMAT_VERSION = 1
STEP_NS = round(SIM_DT * 1e9)
PROFILE = "metis-eval-scenario"

_NUM = {"type": "number"}
_NUMS = {"type": "array", "items": _NUM}
_STRS = {"type": "array", "items": {"type": "string"}}
_POINTS = {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2}}

SCHEMAS: dict[str, tuple[str, bytes]] = {
    "/scenario/header": (
        "metis_eval.ScenarioHeader",
        json_schema(
            "ScenarioHeader",
            {
                "format": {"type": "string"},
                "format_version": {"type": "integer"},
                "id": {"type": "string"},
                "scenario_type": {"type": "string"},
                "family": {"type": "string"},
                "kind": {"type": "string"},
                "parent_id": {"type": "string"},
                "seed": {"type": "integer"},
                "generator_version": {"type": "string"},
                "num_steps": {"type": "integer"},
                "current_index": {"type": "integer"},
                "dt": _NUM,
                "instruction": {"type": "string"},
                "content_hash": {"type": "string"},
                "route": {
                    "type": "object",
                    "properties": {"roadblock_ids": _STRS, "lane_ids": _STRS, "centerline": _POINTS},
                },
            },
        ),
    ),
    "/scenario/map": (
        "metis_eval.RoadMap",
        json_schema(
            "RoadMap",
            {
                "lanes": {"type": "array"},
                "areas": {"type": "array"},
                "stop_lines": {"type": "array"},
                "crosswalks": {"type": "array"},
            },
        ),
    ),
    "/scenario/agents": (
        "metis_eval.Agents",
        json_schema(
            "Agents",
            {
                "ids": {"type": "array", "items": {"type": "integer"}},
                "agent_type": {"type": "array", "items": {"type": "integer"}},
                "length": _NUMS,
                "width": _NUMS,
            },
        ),
    ),
    "/scenario/variants": ("metis_eval.Stage2Variants", json_schema("Stage2Variants", {"variants": {"type": "array"}})),
    "/scenario/ego": (
        "metis_eval.EgoState",
        json_schema(
            "EgoState",
            {
                "step": {"type": "integer"},
                "state": {**_NUMS, "minItems": 11, "maxItems": 11},
                "valid": {"type": "boolean"},
                "command": {"type": "integer"},
            },
        ),
    ),
    "/scenario/tracks": (
        "metis_eval.TrackStates",
        json_schema(
            "TrackStates",
            {
                "step": {"type": "integer"},
                "ids": {"type": "array", "items": {"type": "integer"}},
                "x": _NUMS,
                "y": _NUMS,
                "heading": _NUMS,
                "vx": _NUMS,
                "vy": _NUMS,
            },
        ),
    ),
    "/scenario/lights": (
        "metis_eval.LightStates",
        json_schema(
            "LightStates",
            {
                "step": {"type": "integer"},
                "group_ids": {"type": "array", "items": {"type": "integer"}},
                "states": {"type": "array", "items": {"type": "integer"}},
            },
        ),
    ),
}


WALK_HEADER_SCHEMA = (
    "metis_eval.WalkScenarioHeader",
    json_schema(
        "WalkScenarioHeader",
        {
            **json.loads(SCHEMAS["/scenario/header"][1])["properties"],
            "walk": {"type": "object", "properties": {"target": {**_NUMS, "minItems": 2, "maxItems": 2}}},
        },
    ),
)
"""A walking scene's header schema: the driving one plus its walk task. Driving scenes keep the
old schema, so their files stay byte for byte what they were."""


PROTO_TOPICS = {"/map": SceneUpdate, "/scene": SceneUpdate, "/tf": FrameTransform, "/tf/scene": FrameTransform}


def _header_schema_names() -> tuple[str, str]:
    return SCHEMAS["/scenario/header"][0], WALK_HEADER_SCHEMA[0]


def write_scenario(scenario: Scenario, path: str | os.PathLike) -> Path:
    """Validate ``scenario`` and write it as one MCAP file (via a temporary file, atomically).

    Returns:
        The path written.
    """
    scenario.validate()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as stream:
        _write(scenario, stream)
    os.replace(tmp, path)
    return path


def scenario_bytes(scenario: Scenario) -> bytes:
    """The scenario log as bytes (identical to the file :func:`write_scenario` writes)."""
    scenario.validate()
    stream = io.BytesIO()
    _write(scenario, stream)
    return stream.getvalue()


# The bytes each scenario read from a log came from, for as long as that scenario lives. A
# recording carries its scene's log: attaching the file it was read from, byte for byte, costs
# nothing, while encoding it again costs most of a recording's start (0.63 s of 0.67 s on a town
# scene). Keyed by the object (Scenario hashes by identity), so a scenario derived from it
# (dataclasses.replace) is encoded afresh.
_SOURCE_BYTES: weakref.WeakKeyDictionary[Scenario, bytes] = weakref.WeakKeyDictionary()


def source_bytes(scenario: Scenario) -> bytes:
    """The log ``scenario`` was read from, byte for byte; one built in memory is encoded.

    Either way the bytes read back (:func:`read_scenario_bytes`) as a scenario with the same
    content hash. Rewriting a log in the current layout is :func:`scenario_bytes`.
    """
    data = _SOURCE_BYTES.get(scenario)
    return scenario_bytes(scenario) if data is None else data


def read_scenario_bytes(data: bytes, name: str) -> Scenario:
    """Read a scenario log held in memory (e.g. embedded in a recording); ``name`` labels errors."""
    return _read(name, data)


def _write(scenario: Scenario, stream) -> None:
    writer = new_writer(stream, chunk_size=512 * 1024)
    writer.start(profile=PROFILE, library=f"metis-eval {FORMAT}/{FORMAT_VERSION}")
    schemas = dict(SCHEMAS)
    if scenario.walk is not None:
        schemas["/scenario/header"] = WALK_HEADER_SCHEMA
    channels = LazyChannels(writer, schemas, PROTO_TOPICS)
    writer.add_metadata(
        FORMAT, {"format_version": str(FORMAT_VERSION), "id": scenario.id, "content_hash": scenario.content_hash}
    )
    origin = fox.scene_origin(scenario)
    _write_static(channels, scenario, origin)
    for step in range(scenario.num_steps):
        _write_step(channels, scenario, step, origin)
    writer.finish()


def header_dict(scenario: Scenario) -> dict[str, Any]:
    """The header message of a scenario log."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "id": scenario.id,
        "scenario_type": scenario.scenario_type.value,
        "family": scenario.family,
        "kind": scenario.kind.value,
        "parent_id": scenario.parent_id,
        "seed": scenario.seed,
        "generator_version": scenario.generator_version,
        "num_steps": scenario.num_steps,
        "current_index": scenario.current_index,
        "dt": SIM_DT,
        "instruction": scenario.instruction,
        "content_hash": scenario.content_hash,
        "route": codec.route_to_dict(scenario.route),
        **({"walk": codec.walk_to_dict(scenario.walk)} if scenario.walk is not None else {}),
    }


def _write_static(channels: LazyChannels, scenario: Scenario, origin) -> None:
    static = {
        "/scenario/header": header_dict(scenario),
        "/scenario/map": codec.roadmap_to_dict(scenario.roadmap),
        "/scenario/agents": codec.agents_to_dict(scenario.tracks),
        "/scenario/variants": {"variants": [codec.variant_to_dict(v) for v in scenario.variants]},
    }
    for topic, data in static.items():
        channels.write(topic, json_bytes(data), 0)
    update = fox.in_scene_frame(fox.map_scene_update(scenario.roadmap, 0), origin)
    channels.write("/map", update.SerializeToString(), 0)
    channels.write("/tf/scene", fox.scene_transform(origin).SerializeToString(), 0)


def _write_step(channels: LazyChannels, scenario: Scenario, step: int, origin) -> None:
    ns = step * STEP_NS
    ego = scenario.ego
    messages = {
        "/scenario/ego": {
            "step": step,
            "state": ego.states[step].tolist(),
            "valid": bool(ego.valid[step]),
            "command": int(scenario.commands[step]),
        },
        "/scenario/tracks": codec.track_step_to_dict(scenario.tracks, step),
        "/scenario/lights": {
            "step": step,
            "group_ids": scenario.lights.group_ids.tolist(),
            "states": scenario.lights.states[:, step].tolist(),
        },
    }
    for topic, data in messages.items():
        channels.write(topic, json_bytes(data), ns, sequence=step)
    if ego.valid[step]:
        channels.write("/tf", fox.ego_transform(ego.states[step], ns).SerializeToString(), ns)
    update = SceneUpdate(entities=fox.log_step_entities(scenario, step, ns, STEP_NS))
    channels.write("/scene", fox.in_scene_frame(update, origin).SerializeToString(), ns)


def read_scenario(path: str | os.PathLike) -> Scenario:
    """Read and validate a scenario log.

    Raises:
        McapFileError: If the file is missing, empty, not MCAP, truncated, not a scenario log,
            violates the schema, or its content hash does not match its header.
    """
    try:
        data = Path(path).read_bytes()  # checked as a container by read_all_strict, with the rest
    except FileNotFoundError:
        raise McapFileError(path, "no such file") from None
    except OSError as err:
        raise McapFileError(path, f"cannot be read ({type(err).__name__}: {err})") from None
    return _read(path, data)


def _read(path: str | os.PathLike, data: bytes) -> Scenario:
    """The scenario in ``data`` (a log's bytes), checked and validated; ``path`` names it in errors."""
    topics, messages = read_all_strict(path, data)
    _check_topics(path, topics)
    by_topic: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for message in messages:
        if message.topic in SCHEMAS:
            by_topic[message.topic].append(_decode(path, message))
    try:
        scenario = _build(by_topic)
        scenario.validate()
    except ValidationError as err:
        raise McapFileError(path, f"schema violation: {err}") from None
    header = by_topic["/scenario/header"][0]
    if header["content_hash"] != scenario.content_hash:
        raise McapFileError(
            path,
            f"content hash mismatch: header says {header['content_hash'][:12]}, "
            f"data hashes to {scenario.content_hash[:12]}",
        )
    _SOURCE_BYTES[scenario] = data
    return scenario


def _check_topics(path: str | os.PathLike, topics: dict[str, str]) -> None:
    missing = [topic for topic in SCHEMAS if topic not in topics]
    if missing:
        raise McapFileError(
            path,
            f"not a metis-eval scenario log: missing channel(s) {', '.join(missing)} "
            f"(found {sorted(topics) or 'none'})",
        )
    for topic, (name, _) in SCHEMAS.items():
        if topic == "/scenario/header" and topics[topic] in _header_schema_names():
            continue
        if topics[topic] != name:
            raise McapFileError(path, f"channel {topic} has schema {topics[topic]!r}, expected {name!r}")


def _decode(path: str | os.PathLike, message: RawMessage) -> dict[str, Any]:
    """One JSON message, parsed with orjson: a third of json's time, a seventh of a scene's reading.

    orjson reads the same values (floats to the same bits); it refuses what json would accept
    and our writer never writes (NaN, integers beyond 64 bits), as not JSON.
    """
    try:
        data = orjson.loads(message.data)
    except (UnicodeDecodeError, orjson.JSONDecodeError) as err:
        raise McapFileError(
            path, f"schema violation: {message.topic} message at t={message.log_time} ns is not JSON ({err})"
        ) from None
    if not isinstance(data, dict):
        raise McapFileError(
            path, f"schema violation: {message.topic} message is {type(data).__name__}, expected an object"
        )
    return data


def _build(by_topic: dict[str, list[dict[str, Any]]]) -> Scenario:
    for topic in ("/scenario/header", "/scenario/map", "/scenario/agents", "/scenario/variants"):
        if len(by_topic[topic]) != 1:
            raise ValidationError(topic, "exactly one message", f"{len(by_topic[topic])}")
    header = by_topic["/scenario/header"][0]
    req = codec.require
    if req(header, "format", "header.format") != FORMAT:
        raise ValidationError("header.format", repr(FORMAT), repr(header["format"]))
    if req(header, "format_version", "header.format_version") != FORMAT_VERSION:
        raise ValidationError("header.format_version", str(FORMAT_VERSION), repr(header["format_version"]))
    num_steps = req(header, "num_steps", "header.num_steps")
    if isinstance(num_steps, bool) or not isinstance(num_steps, int) or num_steps <= 0:
        raise ValidationError("header.num_steps", "a positive integer", repr(num_steps))
    if req(header, "dt", "header.dt") != SIM_DT:
        raise ValidationError("header.dt", str(SIM_DT), repr(header["dt"]))
    ego, commands = codec.ego_from_dicts(by_topic["/scenario/ego"], num_steps)
    return Scenario(
        id=req(header, "id", "header.id"),
        scenario_type=_enum(ScenarioType, req(header, "scenario_type", "header.scenario_type"), "header.scenario_type"),
        family=req(header, "family", "header.family"),
        roadmap=codec.roadmap_from_dict(by_topic["/scenario/map"][0]),
        ego=ego,
        tracks=codec.tracks_from_dicts(by_topic["/scenario/agents"][0], by_topic["/scenario/tracks"], num_steps),
        lights=codec.lights_from_dicts(by_topic["/scenario/lights"], num_steps),
        route=codec.route_from_dict(req(header, "route", "header.route")),
        commands=commands,
        instruction=req(header, "instruction", "header.instruction"),
        current_index=req(header, "current_index", "header.current_index"),
        kind=_enum(SceneKind, req(header, "kind", "header.kind"), "header.kind"),
        parent_id=req(header, "parent_id", "header.parent_id"),
        seed=req(header, "seed", "header.seed"),
        generator_version=req(header, "generator_version", "header.generator_version"),
        variants=tuple(
            codec.variant_from_dict(v, f"variants[{i}]")
            for i, v in enumerate(req(by_topic["/scenario/variants"][0], "variants", "variants"))
        ),
        walk=codec.walk_from_dict(header["walk"], "header.walk") if "walk" in header else None,
    )


def _enum(kind: type, value: Any, field: str):
    try:
        return kind(value)
    except ValueError:
        raise ValidationError(field, f"one of {[k.value for k in kind]}", repr(value)) from None


__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "McapFileError",
    "read_scenario",
    "read_scenario_bytes",
    "scenario_bytes",
    "source_bytes",
    "write_scenario",
]
