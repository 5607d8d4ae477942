"""Run a scoring config over a suite: in process, on a local process pool, or on Ray.

Work is split into chunks of ``batch_size`` scenes; a worker steps a chunk in lockstep (one
``act_batch`` per step) and sends each scene's row the moment the scene finishes; the driver
commits it to the results store at once. A rerun skips scored scenes and retries failures (see
:func:`metis_eval.runs.store.scenes_to_rerun`). One process at a time owns a run directory
(:class:`~metis_eval.runs.guard.RunLock`). Workers, their deadlines and their output:
:mod:`metis_eval.runs.pool`; one chunk: :mod:`metis_eval.runs.chunks`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from metis_eval.runs.chunks import (
    RunIdentity,
    Sink,
    Task,
    make_pinned,
    run_chunk,
    start_worker,
)
from metis_eval.runs.config import Execution, ScoreConfig, checkpoint_digest, scenes_digest
from metis_eval.runs.guard import RunLock
from metis_eval.runs.store import ResultStore, SceneRow, file_sha256, scenes_to_rerun
from metis_eval.runs.summary import summarize
from scenarios.suites import Suite, load_suite

__all__ = ["RunIdentity", "RunResult", "Task", "make_pinned", "run", "run_chunk", "start_worker", "summary_path"]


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
        retried: Stored failures this run ran again.
    """

    run_dir: Path
    config_hash: str
    summary: dict[str, Any]
    rows: list[SceneRow]
    skipped: int
    agent_name: str = ""
    oracle: bool = False
    retried: int = 0


def _in_process(agent, identity, suite, tasks: Sequence[Task], run_dir: Path, sink: Sink) -> None:
    for task in tasks:
        run_chunk(agent, identity, suite, task, run_dir, on_row=lambda row: sink([row]))


def _ray(identity, suite, tasks: Sequence[Task], run_dir: Path, execution: Execution, sink: Sink) -> None:
    from metis_eval.runs import ray_backend

    ray_backend.run(identity, suite, tasks, run_dir, execution, sink)


# ---- the driver -----------------------------------------------------------------------


def run(
    config: ScoreConfig,
    execution: Execution | None = None,
    run_dir: str | os.PathLike = "runs/default",
    *,
    progress: Callable[[int, int], None] | None = None,
    agent=None,
    retry_failed: bool = False,
) -> RunResult:
    """Score ``config`` into ``run_dir``, resuming whatever is already there.

    A resumed run skips scored scenes and runs again the ones :func:`scenes_to_rerun` names
    (the harness's failures, repaired scene files; with ``retry_failed`` every failure).
    Whatever building the agent raises (bad checkpoint, unknown agent) is raised before any
    scene runs.

    Args:
        config: What to score (agent, suite, mode, traffic, options).
        execution: How (workers, batch size, backend); default: one isolated worker.
        run_dir: The run directory (results store, recordings, reports).
        progress: Called with (scenes done, scenes total) whenever rows are committed.
        agent (agents.base.BaseAgent | None): A prebuilt agent (default: built from the config;
            also the early checkpoint check).
        retry_failed: Also rerun ``agent_error`` and unchanged ``data_error`` rows.

    Returns:
        The run's rows and summary.

    Raises:
        RunLockedError: If another process is running in ``run_dir``.
    """
    execution = execution or Execution()
    run_dir = Path(run_dir)
    suite = load_suite(config.suite, config.root)
    scene_ids = suite.scene_ids[: config.num_scenes]
    with RunLock(run_dir):
        with contextlib.redirect_stdout(sys.stderr):  # what an agent prints is never the run's output
            agent = agent if agent is not None else make_pinned(config, execution.threads)
        check_task(agent, config)
        sha = checkpoint_digest(agent)
        scenes = scenes_digest([(s, str(suite.row(s)["content_hash"])) for s in scene_ids])
        identity = RunIdentity(config, config.config_hash(sha, scenes), sha)
        with ResultStore(run_dir) as store:
            store.register(identity.config_hash, {**config.to_dict(), "checkpoint_sha256": sha})
            todo, rerun, kept = _resume_plan(store, identity, suite, scene_ids, retry_failed)
            _execute(agent, identity, suite, todo, rerun, kept, run_dir, execution, store, progress)
            rows = [r for r in store.rows(identity.config_hash) if r.scene_id in set(scene_ids)]
        summary = summarize_run(config, rows, expected=len(scene_ids))
        write_summary(run_dir, identity, summary)
    oracle = bool(getattr(agent, "oracle", False))
    return RunResult(run_dir, identity.config_hash, summary, rows, kept, str(agent.name), oracle, len(rerun))


def check_task(agent, config: ScoreConfig) -> None:
    """Refuse a walker on a driving suite and a driver on a walking suite, before any scene runs.

    Raises:
        ValueError: One line naming the agent's task and the suite's.
    """
    task = getattr(agent, "task", "drive")
    if task != config.task:
        raise ValueError(task_mismatch(str(agent.name), task, config))


def task_mismatch(agent: str, task: str, config: ScoreConfig) -> str:
    """The one line saying an agent of ``task`` cannot run on the config's suite."""
    does = {"walk": "walks (urban navigation)", "drive": "drives"}
    kind = {"walk": "a walking suite", "drive": "a driving suite"}
    hint = {"walk": "citywalk-mini", "drive": "mini"}[task]
    return f"agent {agent} {does[task]}; suite {config.suite} is {kind[config.task]} (try --suite {hint})"


def summarize_run(config: ScoreConfig, rows: list[SceneRow], *, expected: int | None = None) -> dict:
    """A run's headline: driving's (:func:`summarize`) or a walking run's CityWalker table or rates."""
    if config.task == "walk":
        from metis_eval.walking.summary import summarize_walks

        return summarize_walks(rows, mode=config.mode, expected=expected)
    return summarize(rows, expected=expected)


def traffic_warning(config: ScoreConfig) -> str | None:
    """What reactive traffic cannot do on the run's scenes, if anything: maps without a lane graph.

    On such a map (an imported log whose format gives no lane connectivity and whose lanes do
    not meet) reactive vehicles stop where their lane ends; the run goes on and says so.
    """
    if config.traffic == "log":
        return None
    suite = load_suite(config.suite, config.root)
    names = suite.without_lane_graph(suite.scene_ids[: config.num_scenes])
    if not names:
        return None
    listed = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
    return (
        f"warning: {len(names)} scenes of {config.suite} have maps without lane connectivity ({listed}): "
        f"{config.traffic} vehicles there stop where their lane ends; --traffic log replays them"
    )


def _resume_plan(store: ResultStore, identity: RunIdentity, suite: Suite, scene_ids, retry_failed: bool):
    """(scenes to run in order, stored scenes to run again, stored scenes kept)."""
    wanted = set(scene_ids)
    stored = [r for r in store.rows(identity.config_hash) if r.scene_id in wanted]
    hashes = {r.scene_id: file_sha256(suite.path(r.scene_id)) for r in stored if r.outcome == "data_error"}
    rerun = scenes_to_rerun(stored, hashes, retry_failed)
    done = {r.scene_id for r in stored} - rerun
    return [s for s in scene_ids if s not in done], rerun, len(done)


def _execute(agent, identity, suite, todo, rerun, kept, run_dir, execution: Execution, store, progress) -> None:
    """Run the scenes of ``todo`` on the chosen backend, committing each row as it arrives."""
    tasks = [Task(tuple(todo[i : i + execution.batch_size])) for i in range(0, len(todo), execution.batch_size)]
    total, finished = kept + len(todo), [kept]

    def sink(rows: list[SceneRow]) -> None:
        for row in rows:
            if row.scene_id in rerun:
                store.replace(row)
                finished[0] += 1
            else:
                finished[0] += store.put(row)
        if progress is not None:
            progress(finished[0], total)

    if progress is not None:
        progress(finished[0], total)
    if execution.backend == "ray":
        _ray(identity, suite, tasks, run_dir, execution, sink)
    elif execution.isolate and tasks:
        from metis_eval.runs.pool import local_pool

        local_pool(identity, suite, tasks, run_dir, execution, sink)
    else:
        with contextlib.redirect_stdout(sys.stderr):
            _in_process(agent, identity, suite, tasks, run_dir, sink)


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
