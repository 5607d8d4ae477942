"""Read rollout recordings into typed objects (strict, or tolerant of a truncated file)."""

from __future__ import annotations

import dataclasses
import json
import os
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from metis_eval.recording.format import FORMAT, FORMAT_VERSION, SCENARIO_ATTACHMENT, SCHEMAS
from scenarios.logs import Tracks
from scenarios.mcap_io import read_scenario_bytes
from scenarios.mcap_util import McapFileError, RawMessage, read_all_strict, read_attachments, salvage
from scenarios.scenario import Scenario


@dataclasses.dataclass(frozen=True)
class StageStart:
    """A closed-loop stage as it began.

    Attributes:
        stage: 1 or 2.
        start: Log step it starts at.
        config: The environment config (``EnvConfig`` fields).
        ego: (11,) ego state at the start.
        agents: Agents at the start.
        history: (14, 11) ego states before the stage (for HC), or None.
    """

    stage: int
    start: int
    config: dict[str, Any]
    ego: np.ndarray
    agents: Tracks
    history: np.ndarray | None


@dataclasses.dataclass(frozen=True)
class StepRecord:
    """One closed-loop plan and what it drove.

    Attributes:
        stage: 1 or 2.
        step: Log step the plan was issued at.
        plan: (8, 3) the plan in the ego frame (m, m, rad).
        plan_info: What the agent attached.
        issued_from: (11,) the ego state it was issued from.
        logged_start: Whether it was tracked NAVSIM-style (steering zeroed).
        ego: (n, 11) the ego after each driven tick.
        agents: The agents after each driven tick.
        reward: The step's reward.
        subscores: The plan's one-shot sub-scores.
        events: Events on the driven ticks.
        observation: Ego status, command and instruction the agent saw.
    """

    stage: int
    step: int
    plan: np.ndarray
    plan_info: dict[str, Any]
    issued_from: np.ndarray
    logged_start: bool
    ego: np.ndarray
    agents: tuple[Tracks, ...]
    reward: float
    subscores: dict[str, float]
    events: dict[str, Any]
    observation: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class FrameRecord:
    """One pseudo-mode frame.

    Attributes:
        key: ``orig``, ``prev``, ``s2/<k>`` or ``s2/<k>/prev``.
        stage: 1 or 2.
        step: Log step of the frame.
        plan: (8, 3) the plan.
        plan_info: What the agent attached.
        ego: (11,) the ego state at the frame.
        epdms: The frame's EPDMS.
        pdms: The frame's PDMS.
        subscores: The frame's sub-scores.
        observation: Ego status, command and instruction.
    """

    key: str
    stage: int
    step: int
    plan: np.ndarray
    plan_info: dict[str, Any]
    ego: np.ndarray
    epdms: float
    pdms: float
    subscores: dict[str, float]
    observation: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class Recording:
    """A recorded rollout.

    Attributes:
        path: The file.
        header: Agent, options, checkpoint, scene, mode, config (``/rollout/header``).
        scenario: The scene, from the embedded scenario log.
        stages: Closed-loop stage starts.
        steps: Closed-loop plans in order.
        frames: Pseudo-mode frames in log-time order (t0 - 0.5 s, t0, then the stage-2 frames;
            protocol order within one step).
        result: The recorded result (``/rollout/result``), None if the file was cut before it.
        complete: Whether the file was closed by its writer.
        lost_bytes: Bytes that could not be read (tolerant mode, truncated file).
        num_images: Camera frames in the file.
        images: (log time ns, JPEG bytes) of the camera, when read with ``images=True``.
    """

    path: Path
    header: dict[str, Any]
    scenario: Scenario
    stages: tuple[StageStart, ...]
    steps: tuple[StepRecord, ...]
    frames: tuple[FrameRecord, ...]
    result: dict[str, Any] | None
    complete: bool
    lost_bytes: int
    num_images: int
    images: tuple[tuple[int, bytes], ...] = ()

    @property
    def mode(self) -> str:
        """``pseudo`` or ``closed-loop``."""
        return self.header["mode"]

    @property
    def scene_id(self) -> str:
        """The scene."""
        return self.header["scene_id"]


def read_recording(path: str | os.PathLike, *, strict: bool = True, images: bool = False) -> Recording:
    """Read a rollout recording.

    Args:
        path: The ``.mcap`` (or a ``.mcap.part`` left by a killed run).
        strict: Raise on any damage. Tolerant (False): recover every complete chunk of a
            truncated file; ``lost_bytes`` and ``complete`` say what was lost.
        images: Also return the camera JPEGs.

    Raises:
        McapFileError: For a missing, empty, foreign, truncated (strict) or schema-violating
            file, naming the file and the problem.
    """
    path = Path(path)
    if strict:
        topics, messages = read_all_strict(path)
        attachments, complete, lost = read_attachments(path), True, 0
    else:
        found = salvage(path)
        topics, messages, attachments = found.topics, found.messages, found.attachments
        complete, lost = found.complete, found.lost_bytes
    _check_topics(path, topics)
    if SCENARIO_ATTACHMENT not in attachments:
        cut = "" if complete else f"; the file was cut ({lost} bytes unreadable) before the attachment ended"
        raise McapFileError(path, f"no {SCENARIO_ATTACHMENT} attachment (the scene the rollout drove){cut}")
    scenario = read_scenario_bytes(attachments[SCENARIO_ATTACHMENT], f"{path}[{SCENARIO_ATTACHMENT}]")
    by_topic = decode_json_channels(path, messages, SCHEMAS)
    return _build(path, by_topic, scenario, complete, lost, messages, images)


def _check_topics(path: Path, topics: dict[str, str]) -> None:
    if "/rollout/header" not in topics:
        raise McapFileError(
            path, f"not a metis-eval rollout recording: no /rollout/header channel (found {sorted(topics) or 'none'})"
        )
    for topic, (name, _) in SCHEMAS.items():
        if topic in topics and topics[topic] != name:
            raise McapFileError(path, f"channel {topic} has schema {topics[topic]!r}, expected {name!r}")


def decode_json_channels(
    path: Path, messages: list[RawMessage], schemas: dict[str, tuple[str, bytes]]
) -> dict[str, list[dict[str, Any]]]:
    """The JSON messages of ``schemas``' topics by topic, each checked for its schema's required keys.

    Raises:
        McapFileError: Naming the file, the topic and the log time of a message that is not a
            JSON object or lacks a required key.
    """
    by_topic: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for message in messages:
        if message.topic not in schemas:
            continue
        try:
            data = json.loads(message.data)
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise McapFileError(path, f"schema violation: {message.topic} at t={message.log_time} ns: {err}") from None
        if not isinstance(data, dict):
            raise McapFileError(path, f"schema violation: {message.topic} is {type(data).__name__}, expected an object")
        missing = [k for k in json.loads(schemas[message.topic][1])["required"] if k not in data]
        if missing:
            raise McapFileError(path, f"schema violation: {message.topic} at t={message.log_time} ns lacks {missing}")
        by_topic[message.topic].append(data)
    return by_topic


def _build(path, by_topic, scenario, complete, lost, messages, images) -> Recording:
    headers = by_topic["/rollout/header"]
    if len(headers) != 1:
        raise McapFileError(path, f"schema violation: expected one /rollout/header message, found {len(headers)}")
    header = headers[0]
    if header["format"] != FORMAT or header["format_version"] != FORMAT_VERSION:
        raise McapFileError(
            path,
            f"unsupported recording format {header['format']!r} v{header['format_version']} "
            f"(this reader reads {FORMAT!r} v{FORMAT_VERSION})",
        )
    if header["content_hash"] != scenario.content_hash:
        raise McapFileError(path, "the embedded scenario does not match the header's content hash")
    results = by_topic["/rollout/result"]
    try:
        stages = tuple(_stage(d, scenario.tracks) for d in by_topic["/rollout/stage"])
        steps = tuple(_step(d, scenario.tracks) for d in by_topic["/rollout/step"])
        # a strict read is in log-time order already; a tolerant one is in file order, which older
        # recorders wrote in protocol order
        frames = tuple(sorted((_frame(d) for d in by_topic["/rollout/frame"]), key=lambda f: f.step))
    except (KeyError, TypeError, ValueError) as err:
        raise McapFileError(path, f"schema violation: {type(err).__name__}: {err}") from None
    camera = [(m.log_time, m.data) for m in messages if m.topic == "/camera"]
    return Recording(
        path=path,
        header=header,
        scenario=scenario,
        stages=stages,
        steps=steps,
        frames=frames,
        result=results[-1] if results else None,
        complete=complete,
        lost_bytes=lost,
        num_images=len(camera),
        images=tuple((ns, _jpeg_payload(data)) for ns, data in camera) if images else (),
    )


def snapshot_from(data: dict[str, Any], tracks: Tracks) -> Tracks:
    """The agents at one step (a one-step ``Tracks`` of the scene's ``tracks``) from their JSON form."""
    arrays = {k: np.asarray(data[k], dtype=np.float64)[:, None] for k in ("x", "y", "heading", "vx", "vy")}
    return tracks.at(0).with_states(**arrays, valid=np.asarray(data["valid"], dtype=bool)[:, None])


def _stage(d: dict[str, Any], tracks: Tracks) -> StageStart:
    history = None if d["history"] is None else np.asarray(d["history"], dtype=np.float64)
    agents = snapshot_from(d["agents"], tracks)
    return StageStart(int(d["stage"]), int(d["start"]), d["config"], np.asarray(d["ego"]), agents, history)


def _step(d: dict[str, Any], tracks: Tracks) -> StepRecord:
    return StepRecord(
        stage=int(d["stage"]),
        step=int(d["step"]),
        plan=np.asarray(d["plan"], dtype=np.float64).reshape(8, 3),
        plan_info=d["plan_info"],
        issued_from=np.asarray(d["issued_from"], dtype=np.float64),
        logged_start=bool(d["logged_start"]),
        ego=np.asarray(d["ego"], dtype=np.float64).reshape(-1, 11),
        agents=tuple(snapshot_from(a, tracks) for a in d["agents"]),
        reward=float(d["reward"]),
        subscores=d["subscores"],
        events=d["events"],
        observation=d["observation"],
    )


def _frame(d: dict[str, Any]) -> FrameRecord:
    return FrameRecord(
        key=str(d["key"]),
        stage=int(d["stage"]),
        step=int(d["step"]),
        plan=np.asarray(d["plan"], dtype=np.float64).reshape(8, 3),
        plan_info=d["plan_info"],
        ego=np.asarray(d["ego"], dtype=np.float64),
        epdms=float(d["epdms"]),
        pdms=float(d["pdms"]),
        subscores=d["subscores"],
        observation=d["observation"],
    )


def _jpeg_payload(data: bytes) -> bytes:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    message = CompressedImage()
    message.ParseFromString(data)
    return bytes(message.data)
