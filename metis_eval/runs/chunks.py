"""One chunk of a run: the scenes a worker drives in lockstep, and the rows they become.

Shared by every backend (in process, the local pool, Ray actors): building the agent, loading
the scenes, driving them, turning each scene's end into its row the moment it ends, and the rows
of scenes whose worker was lost.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import os
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from metis_eval.recording import McapRecorder
from metis_eval.recording.recorder import recording_path
from metis_eval.rollout import RolloutOptions, RolloutSubscriber, SceneResult, failed, run_scenes
from metis_eval.runs.config import ScoreConfig
from metis_eval.runs.store import SceneRow, file_sha256
from scenarios.suites import Suite, load_suite
from scenarios.types import SIM_DT, STAGE_STEPS

MAX_ATTEMPTS = 2
RECORDINGS = "recordings"


@dataclasses.dataclass(frozen=True)
class Task:
    """Scenes for one worker call."""

    scene_ids: tuple[str, ...]
    attempt: int = 1


@dataclasses.dataclass(frozen=True)
class RunIdentity:
    """What every row of a run shares."""

    config: ScoreConfig
    config_hash: str
    checkpoint_sha256: str


def make(config: ScoreConfig):
    """The run's agent (in a worker process; the driver builds none: :class:`AgentFacts`)."""
    from agents import make_agent

    return make_agent(config.agent, **config.options)


@contextlib.contextmanager
def environment(values: Mapping[str, str]) -> Iterator[None]:
    """Set environment variables for the duration of the block, then restore them as they were."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def pin_threads(threads: int) -> None:
    """Fix BLAS and torch threads for this process (workers must not oversubscribe the cores)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)


# ---- one chunk ------------------------------------------------------------------------


def row_for(identity: RunIdentity, result: SceneResult, scene: SceneFiles, recording: str, attempt: int) -> SceneRow:
    """A store row from a scene result."""
    config = identity.config
    return SceneRow(
        config_hash=identity.config_hash,
        scene_id=result.scene_id,
        scenario_type=result.scenario_type,
        scenario_hash=scene.content_hash,
        file_sha256=scene.file_sha256,
        checkpoint_sha256=identity.checkpoint_sha256,
        agent=config.agent,
        suite=config.suite,
        mode=config.mode,
        traffic=config.traffic,
        protocol=config.protocol,
        outcome=result.outcome,
        error=result.error,
        epdms=float(result.epdms),
        pdms=float(result.pdms),
        subscores={k: float(v) for k, v in result.subscores.items()},
        stages=tuple(
            {"stage": s.stage, "epdms": float(s.epdms), "pdms": float(s.pdms), "subscores": dict(s.subscores)}
            for s in result.stages
        ),
        recording=recording,
        attempts=attempt,
        wall_s=float(result.wall_s),
        task=result.task,
        details=dict(result.details),
    )


@dataclasses.dataclass(frozen=True)
class SceneFiles:
    """What a row records about the scene it ran: its content hash and its file's bytes."""

    content_hash: str = ""
    file_sha256: str = ""


class _RowWriter(RolloutSubscriber):
    """A rollout subscriber that turns each scene's end into its row, the moment it ends.

    It listens only to scenes' ends: the protocol's other events keep their default (nothing).
    """

    def __init__(self, identity: RunIdentity, run_dir: Path, attempt: int, files: dict, on_row) -> None:
        self.identity, self.run_dir, self.attempt, self.files, self.on_row = identity, run_dir, attempt, files, on_row

    def on_scene_end(self, result: SceneResult) -> None:
        config = self.identity.config
        path = recording_path(self.run_dir / RECORDINGS, result.scene_id, config.mode) if config.record else None
        relative = str(path.relative_to(self.run_dir)) if path is not None and path.exists() else ""
        self.on_row(row_for(self.identity, result, self.files[result.scene_id], relative, self.attempt))


def _options(config: ScoreConfig, batch_size: int = 1) -> RolloutOptions:
    return RolloutOptions(
        mode=config.mode,
        traffic=config.traffic,
        protocol=config.protocol,
        lqr=config.lqr,
        human_filter=config.human_filter,
        batch_size=batch_size,
        step_timeout=config.step_timeout,
        step_scores=config.step_scores,
    )


def run_chunk(
    agent, identity: RunIdentity, suite: Suite, task: Task, run_dir: Path, on_row: Callable | None = None
) -> list[SceneRow]:
    """Drive the chunk's scenes in lockstep; each scene's row goes to ``on_row`` as it finishes.

    Unreadable scenes are ``data_error`` rows. Returns every row, in the order they were made.
    """
    config = identity.config
    walking = config.task == "walk"
    options = _walk_options(config) if walking else _options(config, max(1, len(task.scene_ids)))
    rows: list[SceneRow] = []

    def emit(row: SceneRow) -> None:
        rows.append(row)
        if on_row is not None:
            on_row(row)

    scenes, files = _load_scenes(identity, suite, task, options, emit)
    subscribers: list[Any] = []
    if config.record:  # first, so a scene's recording is closed before its row names it
        subscribers.append(_recorder(identity, run_dir, agent))
    subscribers.append(_RowWriter(identity, run_dir, task.attempt, files, emit))
    if scenes:
        if walking:
            from metis_eval.walking.rollout import walk_scenes

            walk_scenes(agent, scenes, options, subscribers)
        else:
            run_scenes(agent, scenes, options, subscribers)
    return rows


def _load_scenes(identity: RunIdentity, suite: Suite, task: Task, options, emit) -> tuple[list, dict]:
    """The chunk's readable scenes, and each scene's files; every other scene's ``data_error`` row emitted."""
    config = identity.config
    scenes, files = [], {}
    for scene_id in task.scene_ids:
        files[scene_id] = SceneFiles(file_sha256=file_sha256(suite.path(scene_id)))
        try:
            scene = suite.load(scene_id)
        except Exception as err:  # any unreadable scene is that scene's data_error, never the run's end
            result = _failed(config, None, scene_id, options, f"{type(err).__name__}: {err}")
            emit(row_for(identity, result, files[scene_id], "", task.attempt))
            continue
        files[scene_id] = dataclasses.replace(files[scene_id], content_hash=scene.content_hash)
        two_stages = config.task == "drive" and (config.mode == "closed-loop" or config.protocol == "two-stage")
        problem = two_stage_problem(scene) if two_stages else None
        if problem:  # a fact of the scene's data, not of the agent or the harness
            result = _failed(config, scene, scene_id, options, problem)
            emit(row_for(identity, result, files[scene_id], "", task.attempt))
            continue
        scenes.append(scene)
    return scenes, files


def _failed(config: ScoreConfig, scene, scene_id: str, options, error: str) -> SceneResult:
    """A scene's ``data_error`` result, driving's or walking's."""
    if config.task == "walk":
        from metis_eval.walking.rollout import failed_walk

        return failed_walk(scene, options, "data_error", error, scene_id=scene_id)
    return failed(scene, scene_id, options, "data_error", error)


def _recorder(identity: RunIdentity, run_dir: Path, agent):
    config = identity.config
    if config.task == "walk":
        from metis_eval.walking.rollout import WalkRecorder

        header = {
            "agent": config.agent,
            "suite": config.suite,
            "agent_options": {k: str(v) for k, v in config.options.items()},
        }
        if identity.checkpoint_sha256:
            header["checkpoint_sha256"] = identity.checkpoint_sha256
        return WalkRecorder(run_dir / RECORDINGS, header)
    return McapRecorder(
        run_dir / RECORDINGS, suite=config.suite, agent_options=config.options, camera_every=config.camera_every
    )


def _walk_options(config: ScoreConfig):
    from metis_eval.walking.rollout import WalkOptions

    return WalkOptions(mode=config.mode, step_timeout=config.step_timeout)


def two_stage_problem(scenario) -> str | None:
    """Why a scene cannot be driven in two stages (closed loop, two-stage pseudo), or None.

    Both need the log 8 s past t0 (stage 2's traffic replays it), two-stage pseudo also a
    stage-2 start. Imported real scenes near a log's end are one-stage only.
    """
    future = scenario.num_steps - 1 - scenario.current_index
    if future >= 2 * STAGE_STEPS and scenario.variants:
        return None
    held = f"its log holds {future * SIM_DT:.1f} s after t0 and {len(scenario.variants)} stage-2 starts"
    return (
        f"{scenario.id} is one-stage only: {held}; two stages need {2 * STAGE_STEPS * SIM_DT:.1f} s and a start "
        "(score it with --mode pseudo --protocol one-stage)"
    )


def lost_rows(identity: RunIdentity, suite: Suite, task: Task, why: str, outcome: str = "sim_error") -> list[SceneRow]:
    """Rows for scenes whose worker was lost: ``sim_error`` (it died) or ``timeout`` (it was ended)."""
    walking = identity.config.task == "walk"
    options = _walk_options(identity.config) if walking else _options(identity.config)
    rows = []
    for scene_id in task.scene_ids:
        try:
            row = suite.row(scene_id)
            scene, kind = SceneFiles(row["content_hash"], file_sha256(suite.path(scene_id))), row["type"]
        except (KeyError, TypeError):
            scene, kind = SceneFiles(), "unknown"
        if walking:
            from metis_eval.walking.rollout import failed_walk

            result = failed_walk(None, options, outcome, why, scene_id=scene_id)
        else:
            result = failed(None, scene_id, options, outcome, why)
        rows.append(dataclasses.replace(row_for(identity, result, scene, "", task.attempt), scenario_type=kind))
    return rows


Sink = Callable[[list[SceneRow]], None]


def make_pinned(config: ScoreConfig, threads: int):
    """The agent, built with BLAS/torch pinned to ``threads`` (before the import and after it)."""
    pin_threads(threads)  # environment variables count only before torch is imported
    agent = make(config)
    pin_threads(threads)  # torch.set_num_threads once it is
    return agent


def start_worker(config: ScoreConfig, threads: int) -> tuple[Any, Suite]:
    """What every worker (process or Ray actor) does once: its agent and its suite."""
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    return make_pinned(config, threads), load_suite(config.suite, config.root)


@dataclasses.dataclass(frozen=True)
class AgentFacts:
    """What the driver needs to know of the agent, which it never builds itself (a worker tells it).

    Attributes:
        name: The agent's own name (e.g. ``metis[oracle best-of-6]``).
        oracle: Whether it reads privileged ground truth to choose its plan.
        task: ``drive`` or ``walk``.
        checkpoint_sha256: Its weights' sha256 ('' for agents without weights).
    """

    name: str
    oracle: bool = False
    task: str = "drive"
    checkpoint_sha256: str = ""

    @classmethod
    def of(cls, agent) -> AgentFacts:
        """The facts of a built agent."""
        sha = str(getattr(agent, "checkpoint_sha256", "") or "")
        return cls(str(agent.name), bool(getattr(agent, "oracle", False)), str(getattr(agent, "task", "drive")), sha)


class AgentBuildError(RuntimeError):
    """Building the agent raised (in a worker, before any scene ran).

    Attributes:
        cause: What building raised, rebuilt in the driver as the same built-in exception type
            (``TypeError`` for a keyword the agent does not take, ``ValueError`` for a bad
            checkpoint, ...), with the same message.
    """

    def __init__(self, cause: BaseException) -> None:
        super().__init__(str(cause))
        self.cause = cause


REBUILT = (SyntaxError, ModuleNotFoundError, ImportError, TypeError, KeyError, ValueError, OSError, RuntimeError)
"""Exception types a build failure is rebuilt as in the driver (the first in the failure's MRO)."""


def failure_info(err: BaseException) -> dict[str, Any]:
    """A build failure as plain data a pipe can carry (no pickled exception objects)."""
    args = err.args if _plain(err.args) else (str(err),)
    info = {"types": [c.__name__ for c in type(err).__mro__], "args": args, "message": f"{type(err).__name__}: {err}"}
    key = getattr(err, "key", None)  # an AgentOptionError's option, which the CLI's message names
    return info | ({"key": key} if isinstance(key, str) else {})


def rebuilt(info: dict[str, Any]) -> BaseException:
    """The driver's copy of a worker's build failure (see :data:`REBUILT`)."""
    if "AgentOptionError" in info["types"] and "key" in info:
        from agents.registry import AgentOptionError

        return AgentOptionError(info["key"], str(info["args"][0]) if info["args"] else info["message"])
    for kind in REBUILT:
        if kind.__name__ in info["types"]:
            try:
                return kind(*info["args"])
            except TypeError:  # arguments this type does not take: keep the message
                return kind(info["message"])
    return RuntimeError(info["message"])


def _plain(value: Any) -> bool:
    if isinstance(value, tuple | list):
        return all(_plain(v) for v in value)
    return value is None or isinstance(value, str | int | float | bool)


def retry(identity, suite, task: Task, why: str, pending: collections.deque, sink: Sink) -> None:
    """Retry a lost chunk one scene at a time; a scene lost twice becomes ``sim_error``."""
    if task.attempt >= MAX_ATTEMPTS:
        sink(lost_rows(identity, suite, task, f"{why}, on {task.attempt} attempts"))
        return
    for scene_id in task.scene_ids:
        pending.append(Task((scene_id,), task.attempt + 1))
