"""The Metis training-data builder: clips, target plans and ego status from scenario logs.

For every scene, starts every ``start_stride`` log steps (from the scene's current time until 4 s
before the log ends):

- a **logged start**: the expert's state; the target is the expert's next 8 poses (0.5 .. 4 s) in
  its ego frame; the clip is the front camera at the start and at those 8 future times, with the
  logged traffic; the ego status is the logged velocity, longitudinal acceleration and, as lateral
  acceleration, speed times the yaw rate over the last 0.5 s (what the agent computes from its
  pose history, see ``_turning``);
- ``perturbed`` **recovery starts**: the expert's state shifted sideways, turned and sped up or
  slowed down (as NAVSIM's navhard stage-2 starts are), and as target the LQR tracker's drive
  back onto the logged path (the offset fades out over ``rejoin_s``), so a closed-loop driver
  learns to return to its lane instead of compounding its own errors. Its future frames are
  rendered along that recovery drive.

Frames are rendered at the environment's camera resolution (128 px) and area-averaged to the
model's with the same function the agent applies to live frames, so training and inference
see identical pixels. The result is deterministic for a given suite, spec and seed.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import json
import multiprocessing
import os
from pathlib import Path

import numpy as np

from agents.metis.normalization import centripetal_acceleration, resize_frames
from agents.metis.train import TrainingData
from metis_eval.env.core import scene_boxes
from metis_eval.sensors.camera import CameraConfig, FrontCamera
from scenarios.commands import command_at
from scenarios.geometry import to_local, wrap_angle
from scenarios.kinematics import simulate_reference, tracking_start_state
from scenarios.scenario import Scenario
from scenarios.suites import Suite
from scenarios.types import HISTORY_STEPS, PLAN_POSES, STAGE_STEPS

BUILDER_VERSION = "3"  # 3: the lateral acceleration is speed x yaw rate (was the logged one)
LATERAL_ACCELERATION = "yaw_rate"
"""What a sample's lateral acceleration is (written to the checkpoint, read by the agent's ``auto``)."""
PLAN_STRIDE = 5  # log steps between plan poses (0.5 s)


@dataclasses.dataclass(frozen=True)
class DataSpec:
    """How samples are drawn from each scene.

    Attributes:
        image_height: Model image height (frames are resized to it).
        image_width: Model image width.
        camera: The camera frames are rendered with (the environment's default).
        start_stride: Log steps between starts (5 = every 0.5 s).
        perturbed: Recovery starts per logged start.
        lateral_m: Maximum sideways shift of a recovery start in m.
        heading_rad: Maximum heading change in rad.
        speed_ratio: Maximum relative speed change.
        rejoin_s: Time over which the recovery target returns to the logged path in s.
        seed: Seeds the perturbations.
    """

    image_height: int = 64
    image_width: int = 64
    camera: CameraConfig = CameraConfig()
    start_stride: int = 5
    perturbed: int = 1
    lateral_m: float = 1.2
    heading_rad: float = 0.12
    speed_ratio: float = 0.2
    rejoin_s: float = 2.5
    seed: int = 0

    def key(self, scene_hashes: list[str]) -> str:
        """A digest of the spec, the builder version and the scenes: the cache key."""
        payload = json.dumps([BUILDER_VERSION, dataclasses.asdict(self), scene_hashes], sort_keys=True, default=str)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    def build(self, suite: Suite, **options) -> TrainingData:
        """:func:`build_training_data` with this spec."""
        return build_training_data(suite, self, **options)


def start_steps(scenario: Scenario, stride: int) -> range:
    """Log steps a sample may start at (the whole 4 s future must be logged and valid)."""
    last = scenario.num_steps - 1 - STAGE_STEPS
    return range(HISTORY_STEPS, last + 1, stride)


def _recovery(log: np.ndarray, step: int, rng: np.random.Generator, spec: DataSpec) -> tuple[np.ndarray, np.ndarray]:
    """A perturbed start state and the tracked (41, 11) drive back onto the logged path."""
    start = log[step].copy()
    lateral = rng.uniform(-spec.lateral_m, spec.lateral_m)
    dheading = rng.uniform(-spec.heading_rad, spec.heading_rad)
    heading = start[2]
    offset = np.array([-np.sin(heading), np.cos(heading)]) * lateral
    start[:2] += offset
    start[2] = wrap_angle(heading + dheading)
    start[3] *= 1.0 + rng.uniform(-spec.speed_ratio, spec.speed_ratio)
    k = np.arange(STAGE_STEPS + 1)
    fade = 0.5 * (1.0 + np.cos(np.pi * np.minimum(k / (spec.rejoin_s * 10.0), 1.0)))
    reference = log[step : step + STAGE_STEPS + 1, :3].copy()
    reference[:, :2] += fade[:, None] * offset
    reference[:, 2] = wrap_angle(reference[:, 2] + fade * dheading)
    initial = tracking_start_state(start)
    return start, simulate_reference(reference[None], initial)[0]


def _turning(log: np.ndarray, step: int, state: np.ndarray) -> float:
    """The lateral acceleration a sample's model reads: the start's speed times the log's yaw rate.

    The agent reads the same quantity from its pose history (``turning_acceleration``), because
    a simulated state's own lateral acceleration is 0 (NAVSIM's simulator) while a logged one is
    not: trained on the logged value, a model reads a closed-loop ego in mid-turn as going
    straight. A recovery start keeps the log's yaw rate (its offset is a shift, not a turn).
    """
    before = wrap_angle(log[step - PLAN_STRIDE, 2] - log[step, 2])  # heading 0.5 s ago, in the frame of now
    return centripetal_acceleration(float(state[3]), float(before))


def scene_samples(scenario: Scenario, spec: DataSpec, scene_index: int) -> dict[str, np.ndarray]:
    """Every sample of one scene, as arrays with a leading sample axis."""
    camera = FrontCamera(scenario.roadmap, spec.camera)
    log = scenario.ego.states
    rows: dict[str, list] = {k: [] for k in ("frames", "poses", "velocity", "acceleration", "command")}
    for step in start_steps(scenario, spec.start_stride):
        drives = [(log[step], log[step : step + STAGE_STEPS + 1])]
        for j in range(spec.perturbed):
            rng = np.random.default_rng([spec.seed, scene_index, step, j])
            drives.append(_recovery(log, step, rng, spec))
        for state, drive in drives:
            future = drive[PLAN_STRIDE::PLAN_STRIDE][:PLAN_POSES]
            clip = [camera.render(state, scene_boxes(scenario, step, scenario.tracks.at(step)))]
            for i, pose in enumerate(future, start=1):
                t = step + i * PLAN_STRIDE
                clip.append(camera.render(pose, scene_boxes(scenario, t, scenario.tracks.at(t))))
            rows["frames"].append(resize_frames(np.stack(clip), spec.image_height, spec.image_width))
            rows["poses"].append(to_local(future[:, :3], state[:3]))
            rows["velocity"].append(state[[3, 4]])
            rows["acceleration"].append(np.array([state[5], _turning(log, step, state)]))
            rows["command"].append(int(command_at(scenario.roadmap, scenario.route, state[:2])))
    out = {k: np.stack(v) for k, v in rows.items()}
    out["scene_ids"] = np.array([scenario.id] * len(out["poses"]))
    return out


def _scene_job(args: tuple[str, str, DataSpec, int]) -> dict[str, np.ndarray]:
    from scenarios.mcap_io import read_scenario

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    path, _, spec, index = args
    return scene_samples(read_scenario(path), spec, index)


def map_scenes(job, jobs: list, ids: list[str], workers: int, on_scene=None) -> list[dict[str, np.ndarray]]:
    """``job`` over ``jobs`` (one per scene id in ``ids``), in order, in ``workers`` processes.

    ``on_scene`` is called with each scene id as its samples arrive. The result does not depend
    on ``workers``.
    """
    if workers <= 1:
        parts = []
        for sid, item in zip(ids, jobs, strict=True):
            parts.append(job(item))
            if on_scene:
                on_scene(sid)
        return parts
    # forked workers never run torch (frames are resized with numpy): a forked child of a
    # process whose OpenMP pool is running would deadlock in its first parallel torch op
    parts = []
    context = multiprocessing.get_context("spawn")  # fork in a threaded parent can deadlock its child
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
        for sid, part in zip(ids, pool.map(job, jobs, chunksize=4), strict=True):
            parts.append(part)
            if on_scene:
                on_scene(sid)
    return parts


def build_training_data(
    suite: Suite, spec: DataSpec, *, num_scenes: int | None = None, workers: int = 1, on_scene=None
) -> TrainingData:
    """Samples of the first ``num_scenes`` scenes of ``suite`` (all by default), in scene order.

    Args:
        suite: A loaded suite.
        spec: Sampling settings.
        num_scenes: Use only the first scenes.
        workers: Processes rendering scenes in parallel (the result does not depend on it).
        on_scene: Called with the scene id after each scene.
    """
    ids = suite.scene_ids[: num_scenes or None]
    jobs = [(str(suite.path(sid)), sid, spec, i) for i, sid in enumerate(ids)]
    parts = map_scenes(_scene_job, jobs, ids, workers, on_scene)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return TrainingData(
        frames=merged["frames"],
        poses=merged["poses"].astype(np.float64),
        velocity=merged["velocity"].astype(np.float64),
        acceleration=merged["acceleration"].astype(np.float64),
        command=merged["command"].astype(np.int64),
        scene_ids=merged["scene_ids"],
    )


FIELDS = ("frames", "poses", "velocity", "acceleration", "command", "scene_ids")
OPTIONAL_FIELDS = ("target",)
"""Written only when present (walking data)."""


def save_training_data(data: TrainingData, directory: Path) -> None:
    """One ``.npy`` per field (no pickles), written to a temporary directory and renamed."""
    tmp = directory.with_name(directory.name + f".tmp-{os.getpid()}")
    tmp.mkdir(parents=True, exist_ok=True)
    for name in FIELDS + OPTIONAL_FIELDS:
        if getattr(data, name) is not None:
            np.save(tmp / f"{name}.npy", getattr(data, name), allow_pickle=False)
    os.replace(tmp, directory)


def load_training_data(directory: Path) -> TrainingData:
    """Read what :func:`save_training_data` wrote (refusing pickled arrays)."""
    present = [n for n in OPTIONAL_FIELDS if (directory / f"{n}.npy").is_file()]
    names = FIELDS + tuple(present)
    return TrainingData(**{name: np.load(directory / f"{name}.npy", allow_pickle=False) for name in names})


@dataclasses.dataclass(frozen=True)
class Source:
    """One suite of a training mixture and how many of its first scenes it gives.

    Attributes:
        suite: A generated suite's name.
        num_scenes: Its first scenes to use (None: all of them).
    """

    suite: str
    num_scenes: int | None = None

    @classmethod
    def parse(cls, text: str, default_scenes: int | None = None) -> Source:
        """``SUITE`` or ``SUITE:N``; a bare suite takes ``default_scenes``.

        Raises:
            ValueError: Naming the text, when N is not a positive integer or the suite is empty.
        """
        name, sep, count = str(text).partition(":")
        if not name.strip():
            raise ValueError(f"{text!r}: expected SUITE or SUITE:N, found no suite name")
        if not sep:
            return cls(name.strip(), default_scenes)
        if not count.strip().isdigit() or int(count) < 1:
            raise ValueError(f"{text!r}: expected SUITE:N with N a positive number of scenes, found {count!r}")
        return cls(name.strip(), int(count))

    @property
    def label(self) -> str:
        """``suite`` or ``suite:N`` (how a checkpoint names its data)."""
        return self.suite if self.num_scenes is None else f"{self.suite}:{self.num_scenes}"


def mixture_key(keys: list[str]) -> str:
    """One data key for a mixture: a source's own key when there is one, else a digest of all."""
    if len(keys) == 1:
        return keys[0]  # a one-suite run keeps the key (and the checkpoint metadata) it always had
    return hashlib.sha256(json.dumps(keys).encode()).hexdigest()[:16]


def concatenate(parts: list[TrainingData]) -> TrainingData:
    """One training set from several, in order (a mixture's sources, each built and cached alone).

    Raises:
        ValueError: When the parts disagree on having a walking ``target`` (driving and walking
            data cannot be mixed).
    """
    if len(parts) == 1:
        return parts[0]
    if len({p.target is None for p in parts}) > 1:
        raise ValueError("a training mixture cannot mix walking and driving data")
    fields = FIELDS + (() if parts[0].target is None else OPTIONAL_FIELDS)
    return TrainingData(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in fields})


def load_or_build(
    suite: Suite,
    spec: DataSpec,
    cache_root: Path,
    *,
    num_scenes: int | None = None,
    workers: int = 1,
    on_scene=None,
) -> tuple[TrainingData, str]:
    """The training data from the cache under ``cache_root``, built (``spec.build``) and cached on first use.

    ``spec`` is a :class:`DataSpec` (driving) or a
    :class:`~metis_eval.training.walk_data.WalkDataSpec` (walking suites); each builds its own.

    Returns:
        (data, cache key).
    """
    ids = suite.scene_ids[: num_scenes or None]
    key = spec.key([suite.row(sid)["content_hash"] for sid in ids])
    directory = cache_root / f"{suite.name}-{len(ids)}-{key}"
    if (directory / "frames.npy").is_file():
        return load_training_data(directory), key
    data = spec.build(suite, num_scenes=num_scenes, workers=workers, on_scene=on_scene)
    save_training_data(data, directory)
    return data, key
