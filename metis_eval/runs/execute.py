"""Run a scoring config over a suite: in process, on a local process pool, or on Ray.

Work is split into chunks of ``batch_size`` scenes; a worker steps a chunk in lockstep (one
``act_batch`` per step) and returns one row per scene, which the driver commits to the results
store at once. Finished scenes are skipped on a rerun. A worker that dies takes only its chunk
with it: the chunk's scenes are retried once, one scene per task, and a scene that kills its
worker again is stored as ``sim_error``.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import json
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

from metis_eval.recording import McapRecorder
from metis_eval.recording.recorder import recording_path
from metis_eval.rollout import RolloutOptions, SceneResult, failed, run_scenes
from metis_eval.runs.config import Execution, ScoreConfig, checkpoint_digest
from metis_eval.runs.store import ResultStore, SceneRow
from metis_eval.runs.summary import summarize
from scenarios.suites import Suite, load_suite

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


@dataclasses.dataclass(frozen=True)
class RunResult:
    """A finished run.

    Attributes:
        run_dir: Where rows, recordings and the summary are.
        config_hash: The run's key in the store.
        summary: Headline numbers (:func:`metis_eval.runs.summary.summarize`).
        rows: Every scene's row.
        skipped: Scenes that already had rows (a resumed run).
        agent_name: The agent's own name (e.g. ``metis[oracle best-of-6]``).
        oracle: Whether the agent reads privileged ground truth to choose its plan (an upper
            bound that leaderboards mark).
    """

    run_dir: Path
    config_hash: str
    summary: dict[str, Any]
    rows: list[SceneRow]
    skipped: int
    agent_name: str = ""
    oracle: bool = False


def make(config: ScoreConfig):
    """The run's agent (built in the driver first, so a bad checkpoint fails before any scene)."""
    from agents import make_agent

    return make_agent(config.agent, **config.options)


def pin_threads(threads: int) -> None:
    """Fix BLAS and torch threads for this process (workers must not oversubscribe the cores)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)


# ---- one chunk ------------------------------------------------------------------------


def row_for(identity: RunIdentity, result: SceneResult, scenario_hash: str, recording: str, attempt: int) -> SceneRow:
    """A store row from a scene result."""
    config = identity.config
    return SceneRow(
        config_hash=identity.config_hash,
        scene_id=result.scene_id,
        scenario_type=result.scenario_type,
        scenario_hash=scenario_hash,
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
    )


def run_chunk(agent, identity: RunIdentity, suite: Suite, task: Task, run_dir: Path) -> list[SceneRow]:
    """Drive the chunk's scenes in lockstep and return their rows (unreadable scenes: ``data_error``)."""
    config = identity.config
    options = RolloutOptions(
        mode=config.mode,
        traffic=config.traffic,
        protocol=config.protocol,
        lqr=config.lqr,
        human_filter=config.human_filter,
        batch_size=max(1, len(task.scene_ids)),
        step_timeout=config.step_timeout,
        step_scores=config.step_scores,
    )
    rows, scenes = [], []
    for scene_id in task.scene_ids:
        try:
            scenes.append(suite.load(scene_id))
        except Exception as err:  # any unreadable scene is that scene's data_error, never the run's end
            result = failed(None, scene_id, options, "data_error", f"{type(err).__name__}: {err}")
            rows.append(row_for(identity, result, "", "", task.attempt))
    subscribers = []
    if config.record:
        subscribers.append(
            McapRecorder(
                run_dir / RECORDINGS, suite=config.suite, agent_options=config.options, camera_every=config.camera_every
            )
        )
    results = run_scenes(agent, scenes, options, subscribers) if scenes else []
    for scene, result in zip(scenes, results, strict=True):
        path = recording_path(run_dir / RECORDINGS, scene.id, config.mode) if config.record else None
        relative = str(path.relative_to(run_dir)) if path is not None and path.exists() else ""
        rows.append(row_for(identity, result, scene.content_hash, relative, task.attempt))
    return rows


def lost_rows(identity: RunIdentity, suite: Suite, task: Task, why: str) -> list[SceneRow]:
    """``sim_error`` rows for scenes whose worker died on every attempt."""
    config = identity.config
    options = RolloutOptions(mode=config.mode, traffic=config.traffic, protocol=config.protocol, lqr=config.lqr)
    rows = []
    for scene_id in task.scene_ids:
        try:
            scenario_hash, kind = suite.row(scene_id)["content_hash"], suite.row(scene_id)["type"]
        except (KeyError, TypeError):
            scenario_hash, kind = "", "unknown"
        result = failed(None, scene_id, options, "sim_error", why)
        rows.append(dataclasses.replace(row_for(identity, result, scenario_hash, "", task.attempt), scenario_type=kind))
    return rows


# ---- backends -------------------------------------------------------------------------

Sink = Callable[[list[SceneRow]], None]


def _in_process(agent, identity, suite, tasks: Sequence[Task], run_dir: Path, sink: Sink) -> None:
    for task in tasks:
        sink(run_chunk(agent, identity, suite, task, run_dir))


def make_pinned(config: ScoreConfig, threads: int):
    """The agent, built with BLAS/torch pinned to ``threads`` (before the import and after it)."""
    pin_threads(threads)  # environment variables count only before torch is imported
    agent = make(config)
    pin_threads(threads)  # torch.set_num_threads once it is
    return agent


def start_worker(identity: RunIdentity, threads: int) -> tuple[Any, Suite]:
    """What every worker (process or Ray actor) does once: its agent and its suite."""
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    return make_pinned(identity.config, threads), load_suite(identity.config.suite, identity.config.root)


def _worker(conn, identity: RunIdentity, threads: int, run_dir: str) -> None:
    """A local worker process: build the agent once, then run chunks until told to stop."""
    agent, suite = start_worker(identity, threads)
    while True:
        task = conn.recv()
        if task is None:
            return
        rows = run_chunk(agent, identity, suite, task, Path(run_dir))
        conn.send([dataclasses.asdict(r) for r in rows])


class _Pool:
    """Spawned worker processes, each with its own pipe, so a death is pinned to its task."""

    def __init__(self, identity: RunIdentity, execution: Execution, run_dir: Path, num_workers: int) -> None:
        self.ctx = multiprocessing.get_context("spawn")  # fork after torch is loaded can deadlock OpenMP
        self.args = (identity, execution.threads, str(run_dir))
        self.workers: list[tuple[Any, Any]] = [self._spawn() for _ in range(num_workers)]

    def _spawn(self):
        parent, child = self.ctx.Pipe()
        process = self.ctx.Process(target=_worker, args=(child, *self.args), daemon=True)
        process.start()
        child.close()
        return process, parent

    def replace(self, index: int) -> None:
        process, conn = self.workers[index]
        conn.close()
        process.join(timeout=5)
        self.workers[index] = self._spawn()

    def close(self) -> None:
        for _, conn in self.workers:
            with contextlib.suppress(BrokenPipeError, OSError):
                conn.send(None)
        for process, conn in self.workers:
            process.join(timeout=10)
            if process.is_alive():
                process.kill()
            conn.close()


def _local_pool(identity, suite, tasks: Sequence[Task], run_dir: Path, execution: Execution, sink: Sink) -> None:
    pending = collections.deque(tasks)
    pool = _Pool(identity, execution, run_dir, min(execution.workers, len(tasks)))
    busy: dict[int, Task] = {}
    try:
        while pending or busy:
            for index in range(len(pool.workers)):
                if index not in busy and pending:
                    busy[index] = pending.popleft()
                    pool.workers[index][1].send(busy[index])
            handles = {pool.workers[i][1]: i for i in busy} | {pool.workers[i][0].sentinel: i for i in busy}
            for ready in wait(list(handles)):
                index = handles[ready]
                if index not in busy:
                    continue
                process, conn = pool.workers[index]
                rows = _receive(conn) if ready is conn else None
                if rows is not None:
                    sink(rows)
                    del busy[index]
                    continue
                task = busy.pop(index)
                why = f"the worker process died (exit code {process.exitcode}) running this scene"
                _retry(identity, suite, task, why, pending, sink)
                pool.replace(index)
    finally:
        pool.close()


def _receive(conn) -> list[SceneRow] | None:
    try:
        data = conn.recv()
    except (EOFError, OSError):
        return None
    return [SceneRow.from_dict(d) for d in data]


def _retry(identity, suite, task: Task, why: str, pending: collections.deque, sink: Sink) -> None:
    """Retry a lost chunk one scene at a time; a scene lost twice becomes ``sim_error``."""
    if task.attempt >= MAX_ATTEMPTS:
        sink(lost_rows(identity, suite, task, f"{why}, on {task.attempt} attempts"))
        return
    for scene_id in task.scene_ids:
        pending.append(Task((scene_id,), task.attempt + 1))


def _ray(identity, suite, tasks: Sequence[Task], run_dir: Path, execution: Execution, sink: Sink) -> None:
    from metis_eval.runs import ray_backend

    ray_backend.run(identity, suite, tasks, run_dir, execution, sink, _retry)


# ---- the driver -----------------------------------------------------------------------


def run(
    config: ScoreConfig,
    execution: Execution | None = None,
    run_dir: str | os.PathLike = "runs/default",
    *,
    progress: Callable[[int, int], None] | None = None,
    agent=None,
) -> RunResult:
    """Score ``config`` into ``run_dir``, resuming whatever is already there.

    Args:
        progress: Called with (scenes done, scenes total) whenever rows are committed.
        agent: A prebuilt agent (default: built from the config; also the early checkpoint check).

    Raises:
        Whatever building the agent raises (bad checkpoint, unknown agent), before any scene runs.
    """
    execution = execution or Execution()
    run_dir = Path(run_dir)
    suite = load_suite(config.suite, config.root)
    scene_ids = suite.scene_ids[: config.num_scenes]
    agent = agent if agent is not None else make_pinned(config, execution.threads)
    sha = checkpoint_digest(agent)
    identity = RunIdentity(config, config.config_hash(sha), sha)
    with ResultStore(run_dir) as store:
        store.register(identity.config_hash, {**config.to_dict(), "checkpoint_sha256": sha})
        done = store.finished(identity.config_hash)
        todo = [s for s in scene_ids if s not in done]
        tasks = [Task(tuple(todo[i : i + execution.batch_size])) for i in range(0, len(todo), execution.batch_size)]
        finished = [len(set(scene_ids) & done)]

        def sink(rows: list[SceneRow]) -> None:
            for row in rows:
                finished[0] += store.put(row)
            if progress is not None:
                progress(finished[0], len(scene_ids))

        if progress is not None:
            progress(finished[0], len(scene_ids))
        if execution.backend == "ray":
            _ray(identity, suite, tasks, run_dir, execution, sink)
        elif execution.isolate and tasks:
            _local_pool(identity, suite, tasks, run_dir, execution, sink)
        else:
            _in_process(agent, identity, suite, tasks, run_dir, sink)
        rows = [r for r in store.rows(identity.config_hash) if r.scene_id in set(scene_ids)]
    summary = summarize(rows, expected=len(scene_ids))
    write_summary(run_dir, identity, summary)
    skipped = len(set(scene_ids) & done)
    oracle = bool(getattr(agent, "oracle", False))
    return RunResult(run_dir, identity.config_hash, summary, rows, skipped, str(agent.name), oracle)


def summary_path(run_dir: Path, config_hash: str) -> Path:
    """Where a run's summary is written."""
    return Path(run_dir) / f"summary-{config_hash[:12]}.json"


def write_summary(run_dir: Path, identity: RunIdentity, summary: dict[str, Any]) -> Path:
    """Write the run's summary next to its rows (atomically)."""
    path = summary_path(run_dir, identity.config_hash)
    document = {
        "config_hash": identity.config_hash,
        "config": identity.config.to_dict(),
        "checkpoint_sha256": identity.checkpoint_sha256,
        "written_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "summary": summary,
    }
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(document, indent=1, sort_keys=True))
    os.replace(tmp, path)
    return path
