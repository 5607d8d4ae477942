"""Walking training data: CityWalker samples with clips, from walking scenes' logs.

For every walking scene, a sample starts every ``start_stride`` log steps from the scene's
current step while 5 s of future are logged (denser than the evaluation's one per second, the
same definition): the observation is what :func:`metis_eval.walking.observe.observe` gives the
agent at that step (so the camera frame, the target and the velocity input are the inference
path's own), the target the expert's positions 1..5 s ahead in the walker's frame, and the clip
the current frame plus the walker's camera at the 8 times 0.5 .. 4 s ahead along the log (the
video expert's future).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os

import numpy as np

from agents.metis.normalization import resize_frames
from agents.metis.train import TrainingData
from agents.metis.walker import walk_inputs
from metis_eval.training.data import map_scenes
from metis_eval.walking.observe import WALKER_CAMERA, boxes_at, observe, walker_camera
from scenarios.scenario import Scenario
from scenarios.suites import Suite
from scenarios.walking import samples as smp

BUILDER_VERSION = "walk-1"
FRAME_STRIDE = 5
"""Log steps between the clip's future frames (0.5 s)."""
NUM_FUTURE_FRAMES = 8


@dataclasses.dataclass(frozen=True)
class WalkDataSpec:
    """How walking samples are drawn.

    Attributes:
        image_height: Model image height (frames are resized to it).
        image_width: Model image width.
        start_stride: Log steps between sample starts (2 = every 0.2 s: a walk is short, and
            nearby starts differ in what the walker sees and how far it still has to go).
    """

    image_height: int = 64
    image_width: int = 64
    start_stride: int = 2

    def key(self, scene_hashes: list[str]) -> str:
        """A digest of the spec, the builder version, the camera and the scenes: the cache key."""
        payload = [BUILDER_VERSION, dataclasses.asdict(self), dataclasses.asdict(WALKER_CAMERA), scene_hashes]
        return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def build(self, suite: Suite, **options) -> TrainingData:
        """:func:`build_walk_data` with this spec."""
        return build_walk_data(suite, self, **options)


def start_steps(scenario: Scenario, stride: int) -> range:
    """Steps a sample may start at: 5 s of logged future after each."""
    last = scenario.num_steps - 1 - smp.NUM_WAYPOINTS * smp.WAYPOINT_STEPS
    return range(scenario.current_index, last + 1, stride)


def scene_samples(scenario: Scenario, spec: WalkDataSpec) -> dict[str, np.ndarray]:
    """Every sample of one walking scene, as arrays with a leading sample axis."""
    camera = walker_camera(scenario)
    states = scenario.ego.states
    rows: dict[str, list] = {k: [] for k in ("frames", "poses", "velocity", "target")}
    for step in start_steps(scenario, spec.start_stride):
        obs = observe(scenario, step, states[step], states[: step + 1, :2], camera, privileged=False)
        clip = [obs.camera]
        for k in range(1, NUM_FUTURE_FRAMES + 1):
            t = step + k * FRAME_STRIDE
            clip.append(camera.render(states[t], boxes_at(scenario, t)))
        future = states[step + smp.WAYPOINT_STEPS * np.arange(1, smp.NUM_WAYPOINTS + 1), :2]
        velocity, target = walk_inputs(obs)
        rows["frames"].append(resize_frames(np.stack(clip), spec.image_height, spec.image_width))
        rows["poses"].append(smp.to_local_points(future, states[step, :3]))
        rows["velocity"].append(velocity)
        rows["target"].append(target)
    out = {k: np.stack(v) for k, v in rows.items()}
    out["scene_ids"] = np.array([scenario.id] * len(out["poses"]))
    return out


def _scene_job(args: tuple[str, WalkDataSpec]) -> dict[str, np.ndarray]:
    from scenarios.mcap_io import read_scenario

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    path, spec = args
    return scene_samples(read_scenario(path), spec)


def build_walk_data(
    suite: Suite, spec: WalkDataSpec, *, num_scenes: int | None = None, workers: int = 1, on_scene=None
) -> TrainingData:
    """Samples of the first ``num_scenes`` scenes of a walking suite, in scene order.

    Raises:
        ValueError: A scene without a walking task (a driving suite).
    """
    ids = suite.scene_ids[: num_scenes or None]
    parts = map_scenes(_scene_job, [(str(suite.path(sid)), spec) for sid in ids], ids, workers, on_scene)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    n = len(merged["poses"])
    return TrainingData(
        frames=merged["frames"],
        poses=merged["poses"].astype(np.float64),
        velocity=merged["velocity"].astype(np.float64),
        acceleration=np.zeros((n, 2)),
        command=np.zeros(n, dtype=np.int64),
        scene_ids=merged["scene_ids"],
        target=merged["target"].astype(np.float64),
    )
