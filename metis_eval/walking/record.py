"""Walk recordings: one MCAP per scene and mode, viewable in Foxglove, replayed and re-scored from the file.

=====================  ==========================  ===================================================
topic                  schema                      content
=====================  ==========================  ===================================================
/walk/header           metis_eval.WalkHeader       agent, options, checkpoint, scene, suite, mode
/walk/plan             metis_eval.WalkPlan         a plan: its step, the walker's pose, 5 waypoints
/walk/pose             metis_eval.WalkPose         closed loop: the walker at every step
/walk/result           metis_eval.WalkResult       open loop: per-sample metrics; closed: the outcome
/map                   foxglove.SceneUpdate        sidewalks, crosswalks, lanes (once, persistent)
/scene                 foxglove.SceneUpdate        the walker, its target, people, vehicles, lights, the plan
/tf, /tf/scene         foxglove.FrameTransform     world -> walker; scene -> world (once)
/camera                foxglove.CompressedImage    the walker's front camera at every plan
=====================  ==========================  ===================================================

The scenario rides along as the attachment ``scenario.mcap`` (as in driving recordings, whose
time base, ``scene`` frame, write order, 0.1 s slots on ``/scene``, lazily declared channels and
data-section CRC these follow: see :mod:`metis_eval.recording.format`). ``/scene`` shows the log
before t0 (the logged walker and everyone else), then every closed-loop step, or each open-loop
sample held at every slot until the next one; the walker is a person-sized box
(:data:`scenarios.foxglove.WALKER_SIZE_M`) and its target a marker.
Re-scoring (:func:`rescore_walk`) needs nothing else: open loop, it recomputes the samples'
truth and categories from the attached scene and the metrics from the recorded waypoints;
closed loop, it walks the recorded plans again (:func:`metis_eval.walking.evaluate.replay_plans`),
checks every recorded pose bit for bit and judges the walk again. The file is written whole
after the scene was scored, as ``<name>.mcap.part`` renamed when closed.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from metis_eval import __version__
from metis_eval.recording import viewer
from metis_eval.recording.format import AGENT_IDENTITY, SCENARIO_ATTACHMENT, SCENE_FRAME, TIME_BASE
from metis_eval.recording.reader import decode_json_channels
from metis_eval.recording.recorder import PROTO_TOPICS, STEP_NS, jpeg, recording_path
from metis_eval.walking import evaluate as ev
from metis_eval.walking.observe import boxes_at, walker_camera
from scenarios import foxglove as fox
from scenarios.foxglove import WALKER_RGBA as WALKER_RGBA  # re-exported: the walker's look lives in scenarios
from scenarios.foxglove import WALKER_SIZE_M as WALKER_SIZE_M
from scenarios.mcap_io import read_scenario_bytes, source_bytes
from scenarios.mcap_util import (
    LazyChannels,
    McapFileError,
    json_bytes,
    json_schema,
    new_writer,
    read_all_strict,
    read_attachments,
)
from scenarios.scenario import Scenario
from scenarios.walking import samples as smp

WALK_FORMAT = "metis-eval/walk"
WALK_FORMAT_VERSION = 1
WALK_PROFILE = "metis-eval-walk"

_STR, _INT, _OBJ, _BOOL = {"type": "string"}, {"type": "integer"}, {"type": "object"}, {"type": "boolean"}
_NUMS = {"type": "array", "items": {"type": "number"}}
_MATRIX = {"type": "array", "items": _NUMS}
WALK_SCHEMAS: dict[str, tuple[str, bytes]] = {
    "/walk/header": (
        "metis_eval.WalkHeader",
        json_schema(
            "WalkHeader",
            {
                "format": _STR,
                "format_version": _INT,
                "evaluator_version": _STR,
                "scene_id": _STR,
                "content_hash": _STR,
                "suite": _STR,
                "mode": _STR,
                "agent": _STR,
                "agent_options": _OBJ,
                "checkpoint_sha256": _STR,
            },
            ["format", "format_version", "scene_id", "content_hash", "mode", "agent"],
        ),
    ),
    "/walk/plan": (
        "metis_eval.WalkPlan",
        json_schema("WalkPlan", {"step": _INT, "pose": _NUMS, "waypoints": _MATRIX, "arrived": _BOOL}),
    ),
    "/walk/pose": ("metis_eval.WalkPose", json_schema("WalkPose", {"step": _INT, "pose": _NUMS})),
    # "agent" repeats the header's agent identity (optional to readers: files from before it still read)
    "/walk/result": (
        "metis_eval.WalkResult",
        json_schema("WalkResult", {"mode": _STR, "result": _OBJ, "agent": _OBJ}, required=["mode", "result"]),
    ),
}


def _finite_or_none(values: np.ndarray) -> list:
    """JSON numbers with NaN as null (a metric a sample does not count)."""
    return [None if math.isnan(float(v)) else float(v) for v in np.ravel(values)]


def open_loop_result(scene: ev.OpenLoopScene) -> dict[str, Any]:
    """The per-sample metrics of an open-loop scene, as recorded."""
    samples = ev.pooled([scene])
    return {
        "steps": scene.steps.tolist(),
        "truth": scene.truth.tolist(),
        "categories": scene.categories.astype(int).tolist(),
        "l2": samples.l2.tolist(),
        "maoe": _finite_or_none(samples.maoe),
        "aoe": [_finite_or_none(row) for row in samples.aoe],
        "arrival_correct": _finite_or_none(samples.arrival_correct),
    }


def closed_loop_result(walk: ev.ClosedLoopWalk) -> dict[str, Any]:
    """A closed-loop walk's outcome, as recorded."""
    outcome = dataclasses.asdict(walk.outcome)
    return {**outcome, "arrived": walk.outcome.arrived, "safe": walk.outcome.safe, "success": walk.outcome.success}


# ---- writing ---------------------------------------------------------------------------------


class _WalkWriter:
    """One open walk recording."""

    def __init__(self, path: Path, scenario: Scenario, header: dict[str, Any]) -> None:
        self.path, self.scenario = path, scenario
        self.identity = {key: header.get(key) for key in AGENT_IDENTITY}  # repeated in the result
        self.part = path.with_name(path.name + ".part")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = self.part.open("wb")
        self.writer = new_writer(self.stream, chunk_size=1 << 20)
        self.writer.start(profile=WALK_PROFILE, library=f"metis-eval {__version__}")
        self.channels = LazyChannels(self.writer, WALK_SCHEMAS, PROTO_TOPICS)
        self.origin = viewer.scene_origin(scenario)
        metadata = {k: str(v) for k, v in header.items() if not isinstance(v, dict)}
        metadata |= {"time_base": TIME_BASE, "scene_frame": SCENE_FRAME}
        self.writer.add_metadata(WALK_FORMAT, metadata)
        self.json("/walk/header", header, 0)
        self.writer.add_attachment(0, 0, SCENARIO_ATTACHMENT, "application/x-mcap", source_bytes(scenario))
        self.proto("/map", viewer.map_update(scenario, self.origin), 0)
        self.proto("/tf/scene", viewer.scene_transform(self.origin), 0)

    def json(self, topic: str, data: dict[str, Any], ns: int) -> None:
        self.channels.write(topic, json_bytes(data), ns)

    def proto(self, topic: str, message, ns: int) -> None:
        self.channels.write(topic, message.SerializeToString(), ns)

    def history(self, stop: int, hold_last: bool) -> None:
        """The log at steps ``[0, stop)`` (:func:`viewer.log_history`): the logged walker, its target, the rest."""
        for ns, update, transform in viewer.log_history(self.scenario, self.origin, stop, hold_last):
            self.proto("/scene", update, ns)
            if transform is not None:
                self.proto("/tf", transform, ns)
        self.writer.flush()

    def frame(self, step: int, pose: np.ndarray, world_plan: np.ndarray | None, lifetime_ns: int) -> SceneUpdate:
        """The walker, its target and plan, the people, vehicles and lights at ``step`` (Foxglove only).

        Returns:
            The ``/scene`` update written (``scene`` frame), to be shown again at later slots.
        """
        ns = step * STEP_NS
        snapshot = self.scenario.tracks.at(min(step, self.scenario.num_steps - 1))
        entities = viewer.context_entities(self.scenario, snapshot, step, ns, lifetime_ns)
        entities.append(fox.walker_entity(pose, ns, lifetime_ns))
        entities.append(fox.target_entity(self.scenario.walk.target, ns, lifetime_ns))
        if world_plan is not None:
            entities.append(fox.path_entity(world_plan, ns, lifetime_ns, "plan", viewer.PLAN_RGBA))
        update = viewer.in_scene_frame(SceneUpdate(entities=entities), self.origin)
        self.proto("/scene", update, ns)
        self.proto("/tf", fox.ego_transform(np.asarray(pose, dtype=np.float64), ns), ns)
        return update

    def image(self, image: np.ndarray, ns: int) -> None:
        message = CompressedImage(timestamp=fox.stamp(ns), frame_id=fox.EGO_FRAME, data=jpeg(image, 80), format="jpeg")
        self.proto("/camera", message, ns)

    def finish(self, mode: str, result: dict[str, Any]) -> Path:
        message = {"mode": mode, "result": result, "agent": self.identity}
        self.json("/walk/result", message, self.scenario.num_steps * STEP_NS)
        self.writer.finish()
        self.stream.close()
        os.replace(self.part, self.path)
        return self.path


def record_walk(out_dir: str | os.PathLike, scenario: Scenario, header: dict[str, Any], result) -> Path:
    """Write one scored scene (an ``OpenLoopScene`` or a ``ClosedLoopWalk``) to ``out_dir``.

    Args:
        out_dir: Where the file goes (``<scene>.<mode>.mcap``).
        scenario: The walked scene.
        header: Agent, options, suite, checkpoint digest (the format fields are added here).
        result: What :mod:`metis_eval.walking.evaluate` returned for the scene.
    """
    mode = "open-loop" if isinstance(result, ev.OpenLoopScene) else "closed-loop"
    full = {
        "format": WALK_FORMAT,
        "format_version": WALK_FORMAT_VERSION,
        "evaluator_version": __version__,
        "scene_id": scenario.id,
        "content_hash": scenario.content_hash,
        "mode": mode,
        **header,
    }
    writer = _WalkWriter(recording_path(out_dir, scenario.id, mode), scenario, full)
    camera = walker_camera(scenario)
    if mode == "open-loop":
        _write_open(writer, scenario, result, camera)
        return writer.finish(mode, open_loop_result(result))
    _write_closed(writer, scenario, result, camera)
    return writer.finish(mode, closed_loop_result(result))


def _first_step(scenario: Scenario, steps: list[int]) -> int:
    """Where the history ends: the first recorded step, else (nothing recorded) just after t0."""
    return steps[0] if steps else min(scenario.current_index + 1, scenario.num_steps)


def _write_open(writer: _WalkWriter, scenario: Scenario, scene: ev.OpenLoopScene, camera) -> None:
    """Each sample at its step, its ``/scene`` update held at every slot until the next sample."""
    steps = [int(s) for s in scene.steps]
    writer.history(_first_step(scenario, steps), hold_last=not steps)
    slots = viewer.held_slots(steps, scenario.num_steps - 1)
    for i, step in enumerate(steps):
        held = [(slot, lifetime) for slot, shown, lifetime in slots if shown == i]
        ns = step * STEP_NS
        pose = scenario.ego.states[step, :3]
        plan = {"step": step, "pose": pose.tolist(), "waypoints": scene.predicted[i].tolist()}
        writer.json("/walk/plan", {**plan, "arrived": bool(scene.predicted_arrived[i])}, ns)
        update = writer.frame(step, pose, ev.plan_world(pose, scene.predicted[i]), held[0][1])
        writer.image(_render(scenario, camera, step, scenario.ego.states[step]), ns)
        for slot, lifetime in held[1:]:
            writer.proto("/scene", fox.restamped(update, slot * STEP_NS, lifetime), slot * STEP_NS)
        writer.writer.flush()


def _write_closed(writer: _WalkWriter, scenario: Scenario, walk: ev.ClosedLoopWalk, camera) -> None:
    start = scenario.current_index
    writer.history(_first_step(scenario, [start] if len(walk.positions) else []), hold_last=not len(walk.positions))
    plans = {p.step: p for p in walk.plans}
    current = None
    for k, (position, heading) in enumerate(zip(walk.positions, walk.headings, strict=True)):
        step, ns = start + k, (start + k) * STEP_NS
        pose = np.array([position[0], position[1], heading])
        writer.json("/walk/pose", {"step": step, "pose": pose.tolist()}, ns)
        if step in plans:
            current = plans[step]
            record = {"step": step, "pose": current.pose.tolist(), "waypoints": current.waypoints.tolist()}
            writer.json("/walk/plan", {**record, "arrived": current.arrived}, ns)
            state = np.zeros(11)
            state[:3] = pose
            writer.image(_render(scenario, camera, step, state), ns)
        world_plan = ev.plan_world(current.pose, current.waypoints) if current is not None else None
        last = k == len(walk.positions) - 1
        writer.frame(step, pose, world_plan, viewer.FOREVER if last else STEP_NS)
        if step in plans:
            writer.writer.flush()


def _render(scenario: Scenario, camera, step: int, state: np.ndarray) -> np.ndarray:
    return camera.render(state, boxes_at(scenario, step))


# ---- reading and re-scoring ------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class WalkRecording:
    """A walk recording read back.

    Attributes:
        path: The file.
        header: The ``/walk/header`` message.
        scenario: The attached scene.
        plans: Every plan, in order.
        poses: (T', 3) closed loop: the walker at every step from the current one (else empty).
        result: The ``/walk/result`` message's result.
        num_images: Camera frames in the file.
        identity: The agent identity the result repeats from the header (None in older files).
    """

    path: Path
    header: dict[str, Any]
    scenario: Scenario
    plans: tuple[ev.PlanRecord, ...]
    poses: np.ndarray
    result: dict[str, Any]
    num_images: int
    identity: dict[str, Any] | None = None

    @property
    def mode(self) -> str:
        """``open-loop`` or ``closed-loop``."""
        return str(self.header["mode"])


def is_walk_recording(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a complete MCAP whose summary lists a ``/walk/header`` channel.

    False for anything else, damaged files included: the driving reader then says what is wrong.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as stream:
            summary = make_reader(stream).get_summary()
    except (OSError, McapError, ValueError):
        return False
    return summary is not None and any(c.topic == "/walk/header" for c in summary.channels.values())


def read_walk(path: str | os.PathLike) -> WalkRecording:
    """Read a walk recording.

    Raises:
        McapFileError: Naming the file: not a walk recording, no scene attached, a message that
            does not match its schema, or a scene that is not the header's.
    """
    path = Path(path)
    topics, messages = read_all_strict(path)
    if "/walk/header" not in topics:
        raise McapFileError(path, f"not a metis-eval walk recording: no /walk/header (found {sorted(topics)})")
    attachments = read_attachments(path)
    if SCENARIO_ATTACHMENT not in attachments:
        raise McapFileError(path, f"no {SCENARIO_ATTACHMENT} attachment (the scene that was walked)")
    scenario = read_scenario_bytes(attachments[SCENARIO_ATTACHMENT], f"{path}[{SCENARIO_ATTACHMENT}]")
    by_topic = decode_json_channels(path, messages, WALK_SCHEMAS)
    header = _one(path, by_topic, "/walk/header")
    if header["format"] != WALK_FORMAT or header["format_version"] != WALK_FORMAT_VERSION:
        raise McapFileError(path, f"unsupported walk format {header['format']!r} v{header['format_version']}")
    if header["content_hash"] != scenario.content_hash:
        raise McapFileError(path, "the embedded scenario does not match the header's content hash")
    plans = tuple(
        ev.PlanRecord(int(d["step"]), np.array(d["pose"], dtype=np.float64), np.array(d["waypoints"]), d["arrived"])
        for d in by_topic["/walk/plan"]
    )
    poses = np.array([d["pose"] for d in by_topic["/walk/pose"]], dtype=np.float64).reshape(-1, 3)
    ended = _one(path, by_topic, "/walk/result")
    images = sum(1 for m in messages if m.topic == "/camera")
    return WalkRecording(path, header, scenario, plans, poses, ended["result"], images, ended.get("agent"))


def read_walk_images(path: str | os.PathLike) -> list[tuple[int, bytes]]:
    """(log time in ns, JPEG bytes) of every ``/camera`` frame of a walk recording."""
    _, messages = read_all_strict(path)
    return [(m.log_time, CompressedImage.FromString(m.data).data) for m in messages if m.topic == "/camera"]


def _one(path: Path, by_topic: dict[str, list[dict[str, Any]]], topic: str) -> dict[str, Any]:
    if len(by_topic[topic]) != 1:
        raise McapFileError(path, f"expected one {topic} message, found {len(by_topic[topic])} (a cut file?)")
    return by_topic[topic][0]


def walk_summary(recording: WalkRecording) -> dict[str, Any]:
    """What ``metis-eval replay`` prints for a walk recording, as JSON data."""
    header, result = recording.header, recording.result
    if recording.mode == "open-loop":
        l2 = [v for v in result["l2"] if v is not None]
        maoe = [v for v in result["maoe"] if v is not None]
        scores = {
            "samples": len(l2),
            "mean_l2_m": round(float(np.mean(l2)), 4) if l2 else None,
            "mean_maoe_deg": round(float(np.mean(maoe)), 3) if maoe else None,
        }
    else:
        scores = {k: result[k] for k in ("success", "arrived", "safe", "final_distance_m")}
        scores |= {k: v for k, v in result.items() if k.endswith("_step") and v is not None}
    return {
        "file": str(recording.path),
        "scene_id": header["scene_id"],
        "suite": header.get("suite", ""),
        "mode": recording.mode,
        "agent": header["agent"],
        "agent_options": header.get("agent_options", {}),
        "checkpoint_sha256": header.get("checkpoint_sha256", ""),
        "plans": len(recording.plans),
        "camera_frames": recording.num_images,
        "scores": scores,
    }


@dataclasses.dataclass(frozen=True)
class WalkRescored:
    """Re-scoring a walk recording: ``mismatches`` lists every value that differs (empty: exact)."""

    path: Path
    mode: str
    mismatches: tuple[str, ...]
    result: dict[str, Any]

    @property
    def ok(self) -> bool:
        """Every recorded value was recomputed exactly."""
        return not self.mismatches


def rescore_walk(recording: WalkRecording) -> WalkRescored:
    """Recompute the recorded scores from the file alone and compare them exactly.

    First the agent identity: the header's agent, options and checkpoint must be the ones the
    result records (a file without them cannot vouch for its header: a difference too).
    """
    who = _identity_differences(recording)
    if recording.mode == "open-loop":
        result = _rescore_open(recording)
    else:
        walk = ev.replay_plans(recording.scenario, recording.plans)
        result = closed_loop_result(walk)
        poses = np.column_stack([walk.positions, walk.headings])
        if not np.array_equal(poses, recording.poses):
            diff = np.abs(poses - recording.poses).max() if poses.shape == recording.poses.shape else "shape"
            differences = (*who, f"poses: replayed walk differs ({diff})")
            return WalkRescored(recording.path, recording.mode, differences, result)
    mismatches = who + tuple(
        f"{key}: recorded {recording.result.get(key)!r}, recomputed {value!r}"
        for key, value in result.items()
        if recording.result.get(key) != value
    )
    return WalkRescored(recording.path, recording.mode, mismatches, result)


def _identity_differences(recording: WalkRecording) -> tuple[str, ...]:
    if not isinstance(recording.identity, dict):
        wanted = ", ".join(AGENT_IDENTITY)
        return (f"result.agent: expected the agent identity ({wanted}) the header is checked against, found None",)
    return tuple(
        f"header.{key}: the header says {recording.header.get(key)!r}, the result's agent.{key} says "
        f"{recording.identity.get(key)!r}"
        for key in AGENT_IDENTITY
        if recording.header.get(key) != recording.identity.get(key)
    )


def _rescore_open(recording: WalkRecording) -> dict[str, Any]:
    samples = smp.walk_samples(recording.scenario)
    steps = [p.step for p in recording.plans]
    if steps != [s.step for s in samples]:
        found = f"plans at steps {steps}, samples at {[s.step for s in samples]}"
        raise McapFileError(recording.path, f"the plans are not the scene's samples: {found}")
    scene = ev.OpenLoopScene(
        recording.scenario.id,
        np.array(steps),
        np.array([p.waypoints for p in recording.plans], dtype=np.float64),
        np.array([s.waypoints for s in samples]),
        np.array([p.arrived for p in recording.plans], dtype=bool),
        np.array([s.arrived for s in samples], dtype=bool),
        np.array([s.categories for s in samples], dtype=bool),
    )
    return open_loop_result(scene)
