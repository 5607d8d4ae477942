"""The MCAP recorder: a subscriber of the rollout loop, one file per scene and mode.

Crash safety: each file is written as ``<name>.mcap.part`` and flushed (its chunk closed) after
every closed-loop plan, so a killed process loses at most the plan in progress (well under a
second of wall time); a finished scene is closed with its summary and index and renamed to
``<name>.mcap``. The flush points depend only on the rollout, so the same rollout gives the same
chunks and bytes.

Write order: each channel is written in log-time order. A closed-loop file shows the log's
history (steps 0..t0) as soon as it opens; its events then arrive in time order. Pseudo-mode frames
arrive in protocol order (t0, t0 - 0.5 s, then each stage-2 variant at t0 + 4 s and its previous
frame 0.5 s earlier), and only after the whole scene was scored, so they are kept until the scene
ends and written sorted by log step after the history, one chunk per frame step and the 0.1 s
slots it holds (see :mod:`metis_eval.recording.format`).
"""

from __future__ import annotations

import dataclasses
import datetime
import io
import itertools
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from agents.base import Agent
from metis_eval import __version__
from metis_eval.env import core
from metis_eval.names import safe_name
from metis_eval.recording import viewer
from metis_eval.recording.format import (
    AGENT_IDENTITY,
    FORMAT,
    FORMAT_VERSION,
    PROFILE,
    SCENARIO_ATTACHMENT,
    SCENE_FRAME,
    SCHEMAS,
    TIME_BASE,
)
from metis_eval.sensors.camera import CameraConfig, FrontCamera
from scenarios import foxglove as fox
from scenarios.geometry import to_world
from scenarios.logs import Tracks
from scenarios.mcap_io import source_bytes
from scenarios.mcap_util import LazyChannels, json_bytes, new_writer
from scenarios.scenario import Scenario
from scenarios.types import SIM_DT

STEP_NS = round(SIM_DT * 1e9)
PROTO_TOPICS = {
    "/map": SceneUpdate,
    "/scene": SceneUpdate,
    "/tf": FrameTransform,
    "/tf/scene": FrameTransform,
    "/camera": CompressedImage,
    "/camera/predicted": CompressedImage,
}
"""The Foxglove channels of recordings (driving and walking) and their message types."""
PREDICTED_KEY = "predicted_frames"
"""A plan's ``info`` entry with (T, H, W, 3) uint8 predicted future frames (Metis with-video)."""


def recording_path(out_dir: str | os.PathLike, scene_id: str, mode: str) -> Path:
    """Where the recording of ``scene_id`` in ``mode`` goes (always inside ``out_dir``)."""
    return Path(out_dir) / f"{safe_name(scene_id)}.{mode}.mcap"


def jsonable(value: Any) -> Any:
    """Plan info and events as JSON data: numpy scalars and small arrays become numbers and lists."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items() if k != PREDICTED_KEY}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist() if value.size <= 1024 else f"<array {value.shape} {value.dtype}>"
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return repr(value)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


def snapshot_dict(snapshot: Tracks) -> dict[str, list]:
    """An agent snapshot as JSON lists (rows follow the scenario's tracks)."""
    return {
        "x": snapshot.x[:, 0].tolist(),
        "y": snapshot.y[:, 0].tolist(),
        "heading": snapshot.heading[:, 0].tolist(),
        "vx": snapshot.vx[:, 0].tolist(),
        "vy": snapshot.vy[:, 0].tolist(),
        "valid": [bool(v) for v in snapshot.valid[:, 0]],
    }


def config_dict(config) -> dict[str, Any]:
    """An environment config as JSON data (sensor settings included)."""
    return jsonable(dataclasses.asdict(config))


def jpeg(image: np.ndarray, quality: int) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 image (deterministic for the same pixels and quality)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()


class McapRecorder:
    """Records every scene of a rollout to ``out_dir``.

    Args:
        out_dir: Directory for the recordings.
        suite: Suite name for the header.
        agent_options: The options the agent was built with (for the header).
        camera_every: Record the camera at every N-th plan (0: never).
        jpeg_quality: JPEG quality of camera frames (1-95).
        camera: Camera used when the agent did not ask for one (recordings always show the view).

    Attributes:
        paths: Finished recordings, in the order scenes ended.
    """

    def __init__(
        self,
        out_dir: str | os.PathLike,
        *,
        suite: str = "",
        agent_options: Mapping[str, Any] | None = None,
        camera_every: int = 1,
        jpeg_quality: int = 80,
        camera: CameraConfig = CameraConfig(),
    ) -> None:
        if camera_every < 0:
            raise ValueError(f"McapRecorder.camera_every: expected >= 0, found {camera_every}")
        if not 1 <= jpeg_quality <= 95:
            raise ValueError(f"McapRecorder.jpeg_quality: expected 1..95, found {jpeg_quality}")
        self.out_dir = Path(out_dir)
        self.suite, self.agent_options = suite, dict(agent_options or {})
        self.camera_every, self.jpeg_quality, self.camera = camera_every, jpeg_quality, camera
        self.paths: list[Path] = []
        self._open: dict[str, SceneWriter] = {}

    def on_scene_start(self, scenario: Scenario, options, agent: Agent) -> None:
        """Open the scene's file and write its header, map and scenario."""
        if scenario.id in self._open:
            raise ValueError(f"McapRecorder: scene {scenario.id} is already being recorded")
        header = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "evaluator_version": __version__,
            "scene_id": scenario.id,
            "scenario_type": scenario.scenario_type.value,
            "content_hash": scenario.content_hash,
            "suite": self.suite,
            "mode": options.mode,
            "traffic": options.traffic,
            "protocol": options.protocol,
            "agent": str(agent.name),
            "agent_options": jsonable(self.agent_options),
            "checkpoint_sha256": str(getattr(agent, "checkpoint_sha256", "") or ""),
            # batch size and workers never change scores; these do
            "options": {"human_filter": options.human_filter, "lqr": options.lqr},
            "started_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }
        path = recording_path(self.out_dir, scenario.id, options.mode)
        self._open[scenario.id] = SceneWriter(path, scenario, header, self)

    def on_step(self, event) -> None:
        """Record a plan and what it did."""
        self._open[event.scene_id].record(event)

    def on_scene_end(self, result) -> None:
        """Write the result, close the file with its index and make it final."""
        writer = self._open.pop(result.scene_id)
        self.paths.append(writer.finish(result))


class SceneWriter:
    """One open recording.

    Foxglove entities are drawn in the ``scene`` frame (origin: the ego's logged position at t0),
    the JSON channels keep world coordinates; see :mod:`metis_eval.recording.format`.
    """

    def __init__(self, path: Path, scenario: Scenario, header: dict[str, Any], recorder: McapRecorder) -> None:
        self.path, self.scenario, self.recorder = path, scenario, recorder
        self.part = path.with_name(path.name + ".part")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = self.part.open("wb")
        self.writer = new_writer(self.stream, chunk_size=1 << 20)
        self.writer.start(profile=PROFILE, library=f"metis-eval {__version__}")
        self.channels = LazyChannels(self.writer, SCHEMAS, PROTO_TOPICS)
        self.stage, self.row, self.plans = 0, 0, 0
        self.origin = viewer.scene_origin(scenario)
        self._sensor: FrontCamera | None = None
        self._pending: list = []  # pseudo-mode frame events, written sorted when the scene ends
        self.pseudo = header["mode"] == "pseudo"
        self.identity = {key: header[key] for key in AGENT_IDENTITY}  # repeated in the result
        self.writer.add_metadata(FORMAT, self._metadata(header))
        self._json("/rollout/header", header, 0)
        self.writer.flush()  # the header's chunk goes first: a file cut anywhere later still names its run
        self.writer.add_attachment(0, 0, SCENARIO_ATTACHMENT, "application/x-mcap", source_bytes(scenario))
        self._proto("/map", viewer.map_update(scenario, self.origin), 0)
        self._proto("/tf/scene", viewer.scene_transform(self.origin), 0)
        self.writer.flush()
        if not self.pseudo:
            # closed loop drives from t0 on: the log up to t0, the last step kept until the first tick
            self._history(min(scenario.current_index + 1, scenario.num_steps), hold_last=True)
            self.writer.flush()

    def _metadata(self, header: dict[str, Any]) -> dict[str, str]:
        """The header's plain fields, plus what a viewer needs to read times and frames."""
        metadata = {k: str(v) for k, v in header.items() if not isinstance(v, dict)}
        metadata["time_base"] = TIME_BASE
        metadata["t0_log_time_ns"] = str(self.scenario.current_index * STEP_NS)
        metadata["scene_frame"] = SCENE_FRAME
        metadata["scene_frame_origin_in_world"] = f"{float(self.origin[0])!r} {float(self.origin[1])!r}"
        return metadata

    def _json(self, topic: str, data: dict[str, Any], ns: int) -> None:
        self.channels.write(topic, json_bytes(data), ns)

    def _proto(self, topic: str, message, ns: int) -> None:
        self.channels.write(topic, message.SerializeToString(), ns)

    def _history(self, stop: int, hold_last: bool) -> None:
        """The log at steps ``[0, stop)`` on ``/scene`` and ``/tf`` (:func:`viewer.log_history`)."""
        for ns, update, transform in viewer.log_history(self.scenario, self.origin, stop, hold_last):
            self._proto("/scene", update, ns)
            if transform is not None:
                self._proto("/tf", transform, ns)

    # ---- events ---------------------------------------------------------------------------

    def record(self, event) -> None:
        """Record one step event (closed loop) or keep one frame event (pseudo, written at the end)."""
        if event.frame is not None:
            # Frames arrive out of time order, all after the scene was scored: nothing is lost
            # by holding them, and writing them sorted keeps every channel in log-time order.
            self._pending.append(event)
            return
        self._step(event)
        self.plans += 1
        self.writer.flush()

    def _step(self, event) -> None:
        state: core.SimState = event.state
        if state.stage != self.stage:
            self._stage_start(state)
        plan = state.plans[-1]
        rows = range(self.row + 1, state.step - state.start + 1)
        info = event.info
        self._json(
            "/rollout/step",
            {
                "stage": state.stage,
                "step": plan.step,
                "plan": plan.poses.tolist(),
                "plan_info": jsonable(plan.info),
                "issued_from": plan.issued_from.tolist(),
                "logged_start": bool(plan.logged_start),
                "ego": [state.ego[r].tolist() for r in rows],
                "agents": [snapshot_dict(state.agents[r]) for r in rows],
                "reward": float(info.reward),
                "subscores": {k: float(v) for k, v in info.subscores.items()},
                "events": jsonable(info.events),
                "observation": observation_dict(event.observation),
            },
            plan.step * STEP_NS,
        )
        world_plan = to_world(plan.poses, plan.issued_from[:3])
        camera = bool(self.recorder.camera_every) and self.plans % self.recorder.camera_every == 0
        self._images(event, plan.step, plan.issued_from, state.agents[self.row], plan.info, camera)
        for r in rows:
            self._tick(state.start + r, state.ego[r], state.agents[r], world_plan, plan.states)
        self.row = rows.stop - 1

    def _stage_start(self, state: core.SimState) -> None:
        self.stage, self.row = state.stage, 0
        history = None if state.history is None else state.history.tolist()
        self._json(
            "/rollout/stage",
            {
                "stage": state.stage,
                "start": state.start,
                "config": config_dict(state.config),
                "ego": state.ego[0].tolist(),
                "agents": snapshot_dict(state.agents[0]),
                "history": history,
            },
            state.start * STEP_NS,
        )

    def _tick(self, step: int, ego: np.ndarray, snapshot: Tracks, world_plan: np.ndarray, tracked) -> None:
        """One closed-loop tick on ``/scene`` and ``/tf``.

        The entities never expire: the next tick replaces them (same ids), and the last tick's
        stay up until the recording ends instead of vanishing 0.1 s after the drive stops.
        """
        ns = step * STEP_NS
        entities = viewer.ego_entities(ego, world_plan, tracked, ns, viewer.FOREVER)
        entities += viewer.context_entities(self.scenario, snapshot, step, ns, viewer.FOREVER)
        self._proto("/scene", viewer.in_scene_frame(SceneUpdate(entities=entities), self.origin), ns)
        self._proto("/tf", viewer.ego_transform(ego, ns), ns)

    def _write_frames(self) -> None:
        """The log's history, then the held pseudo-mode frames in log-step order.

        Each frame step's chunk holds its frames and its ``/scene`` update, written again at every
        0.1 s slot until the next frame step (the last up to the scenario's last step).
        """
        events = sorted(self._pending, key=lambda e: e.state.step)  # stable: protocol order within a step
        self._pending = []
        groups = [list(g) for _, g in itertools.groupby(events, key=lambda e: e.state.step)]
        steps = [group[0].state.step for group in groups]
        scenario = self.scenario
        # no frames (a failed scene): the log up to t0, held to the end
        first = steps[0] if steps else min(scenario.current_index + 1, scenario.num_steps)
        self._history(first, hold_last=not steps)
        self.writer.flush()
        slots = viewer.held_slots(steps, scenario.num_steps - 1)
        for index, group in enumerate(groups):
            self._frame_step(group, [(step, life) for step, shown, life in slots if shown == index])
            self.writer.flush()

    def _frame_step(self, events: list, slots: list[tuple[int, int]]) -> None:
        """Every frame at one log step (messages, transforms, camera) and the step's ``/scene`` update.

        Args:
            events: The frame events of one log step, in protocol order.
            slots: (slot step, entity lifetime ns) at which the update is shown: the frame step
                itself first, then every step until the next frame step.
        """
        ns = events[0].state.step * STEP_NS
        entities = []
        for event in events:
            self._json("/rollout/frame", frame_dict(event), ns)
            state: core.SimState = event.state
            world_plan = to_world(event.frame.plan, state.ego_state[:3])
            tracked = event.frame.states
            entities += viewer.ego_entities(state.ego_state, world_plan, tracked, ns, STEP_NS, f"/{event.key}")
            self.plans += 1
        first: core.SimState = events[0].state  # the frames of one step see the same logged agents
        entities += viewer.context_entities(self.scenario, first.agents[0], first.step, ns, STEP_NS)
        update = viewer.in_scene_frame(SceneUpdate(entities=entities), self.origin)
        (step, lifetime), later = slots[0], slots[1:]
        self._proto("/scene", fox.restamped(update, step * STEP_NS, lifetime), ns)
        for event in events:
            self._proto("/tf", viewer.ego_transform(event.state.ego_state, ns, viewer.ego_frame(event.key)), ns)
        for event in (e for e in events if e.key == "orig"):
            # the t0 frame was always the first plan of the scene, so it always had a camera frame
            state = event.state
            info = dict(getattr(event.plan, "info", {}) or {})
            self._images(event, state.step, state.ego_state, state.agents[0], info, bool(self.recorder.camera_every))
        for step, lifetime in later:
            self._proto("/scene", fox.restamped(update, step * STEP_NS, lifetime), step * STEP_NS)

    def _images(
        self, event, step: int, ego: np.ndarray, snapshot: Tracks, info: Mapping[str, Any], camera: bool
    ) -> None:
        ns = step * STEP_NS
        if camera:
            image = event.observation.camera
            if image is None:
                image = self._render(step, ego, snapshot)
            self._image("/camera", image, ns)
        predicted = info.get(PREDICTED_KEY)
        if predicted is not None:
            self._image("/camera/predicted", np.concatenate(list(np.asarray(predicted)), axis=1), ns)

    def _render(self, step: int, ego: np.ndarray, snapshot: Tracks) -> np.ndarray:
        if self._sensor is None:
            self._sensor = FrontCamera(self.scenario.roadmap, self.recorder.camera)
        return self._sensor.render(ego, core.scene_boxes(self.scenario, step, snapshot))

    def _image(self, topic: str, image: np.ndarray, ns: int) -> None:
        message = CompressedImage(
            timestamp=fox.stamp(ns),
            frame_id=fox.EGO_FRAME,
            data=jpeg(image, self.recorder.jpeg_quality),
            format="jpeg",
        )
        self._proto(topic, message, ns)

    def finish(self, result) -> Path:
        """Write the held frames (pseudo mode) and the scene's result, close the file and move it into place."""
        if self.pseudo:
            self._write_frames()
        end = max(self.scenario.num_steps, 1) * STEP_NS
        self._json("/rollout/result", {**result_dict(result), "agent": self.identity}, end)
        self.writer.finish()
        self.stream.close()
        os.replace(self.part, self.path)
        return self.path


def frame_dict(event) -> dict[str, Any]:
    """A pseudo-mode frame event as its ``/rollout/frame`` message."""
    state: core.SimState = event.state
    frame = event.frame
    return {
        "key": event.key,
        "stage": event.stage,
        "step": state.step,
        "plan": frame.plan.tolist(),
        "plan_info": jsonable(dict(getattr(event.plan, "info", {}) or {})),
        "ego": state.ego_state.tolist(),
        "epdms": float(frame.epdms),
        "pdms": float(frame.pdms),
        "subscores": {k: float(v) for k, v in frame.subscores.items()},
        "observation": observation_dict(event.observation),
    }


def observation_dict(observation) -> dict[str, Any]:
    """What the agent was told besides images."""
    status = observation.ego_status
    return {
        "velocity": np.asarray(status.velocity).tolist(),
        "acceleration": np.asarray(status.acceleration).tolist(),
        "command": int(status.command),
        "instruction": observation.instruction,
        "time_s": float(observation.time_s),
    }


def result_dict(result) -> dict[str, Any]:
    """A scene result as JSON data."""
    return {
        "outcome": result.outcome,
        "error": result.error,
        "epdms": float(result.epdms),
        "pdms": float(result.pdms),
        "subscores": {k: float(v) for k, v in result.subscores.items()},
        "stages": [
            {"stage": s.stage, "epdms": float(s.epdms), "pdms": float(s.pdms), "subscores": dict(s.subscores)}
            for s in result.stages
        ],
        "wall_s": float(result.wall_s),
    }
