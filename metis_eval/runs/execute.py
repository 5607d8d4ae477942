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
    AgentBuildError,
    AgentFacts,
    RunIdentity,
    Sink,
    Task,
    lost_rows,
    make_pinned,
    run_chunk,
    start_worker,
)
from metis_eval.runs.config import Execution, ScoreConfig, scenes_digest
from metis_eval.runs.guard import RunLock
from metis_eval.runs.store import ResultStore, SceneRow, file_sha256, scenes_to_rerun
from metis_eval.runs.summary import summarize
from scenarios.suites import Suite, load_suite

__all__ = [
    "AgentBuildError",
    "RunIdentity",
    "RunResult",
    "Task",
    "make_pinned",
    "run",
    "run_chunk",
    "start_worker",
    "summary_path",
]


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
    with RunLock(run_dir), _Workers(config, execution, run_dir, agent) as workers:
        facts = workers.facts()
        if facts is not None:
            check_task(facts, config)
        sha = facts.checkpoint_sha256 if facts is not None else ""
        scenes = scenes_digest([(s, str(suite.row(s)["content_hash"])) for s in scene_ids])
        identity = RunIdentity(config, config.config_hash(sha, scenes), sha)
        with ResultStore(run_dir) as store:
            store.register(identity.config_hash, {**config.to_dict(), "checkpoint_sha256": sha})
            todo, rerun, kept = _resume_plan(store, identity, suite, scene_ids, retry_failed)
            plan = _Plan(identity, suite, todo, rerun, kept, run_dir, execution)
            _execute(workers, plan, store, progress)
            rows = [r for r in store.rows(identity.config_hash) if r.scene_id in set(scene_ids)]
        summary = summarize_run(config, rows, expected=len(scene_ids))
        write_summary(run_dir, identity, summary)
    facts = facts or AgentFacts(config.agent)
    return RunResult(run_dir, identity.config_hash, summary, rows, kept, facts.name, facts.oracle, len(rerun))


class _Workers:
    """Where the run's agent lives: worker processes, or (asked for) this process.

    With isolation (the default) the agent is built only in worker processes, and the first
    one's report gives its facts, so no agent code runs in the driver: what its module or
    constructor prints cannot reach the run's output, and a constructor that hangs is ended at
    the step timeout. The Ray backend's workers are its actors'; its facts come from one local
    worker, ended once it has reported. Without isolation the agent is built here (or passed in).
    A prebuilt agent gives the facts; isolated workers still build their own.
    """

    def __init__(self, config: ScoreConfig, execution: Execution, run_dir: Path, agent=None) -> None:
        self.config, self.execution, self.run_dir, self.agent = config, execution, run_dir, agent
        self.pool = None
        self.timed_out = False  # building the agent overstayed the step timeout

    def __enter__(self) -> _Workers:
        return self

    def __exit__(self, *exc) -> None:
        if self.pool is not None:
            self.pool.close()

    def facts(self) -> AgentFacts | None:
        """The agent's facts; None if building it overstayed the step timeout.

        Raises:
            AgentBuildError: What building the agent raised.
        """
        if not self.execution.isolate and self.execution.backend != "ray":
            if self.agent is None:
                with contextlib.redirect_stdout(sys.stderr):  # asked for: the agent runs in this process
                    try:
                        self.agent = make_pinned(self.config, self.execution.threads)
                    except Exception as err:  # the agent's failure, as a worker's would be reported
                        raise AgentBuildError(err) from err
            return AgentFacts.of(self.agent)
        if self.execution.backend == "ray" and self.agent is not None:
            return AgentFacts.of(self.agent)
        from metis_eval.runs.pool import Pool, placement

        gpus = placement(self.config, self.execution.workers)
        self.pool = Pool(self.config, self.execution.threads, self.run_dir, 1, gpus)
        facts = AgentFacts.of(self.agent) if self.agent is not None else self.pool.await_facts()
        self.timed_out = facts is None
        if self.execution.backend == "ray" or self.timed_out:  # Ray's actors build their own
            self.pool.close()
            self.pool = None
        return facts


@dataclasses.dataclass(frozen=True)
class _Plan:
    """The scenes a run drives now, and what it already has."""

    identity: RunIdentity
    suite: Suite
    todo: list[str]
    rerun: set[str]
    kept: int
    run_dir: Path
    execution: Execution


def check_task(facts: AgentFacts, config: ScoreConfig) -> None:
    """Refuse a walker on a driving suite and a driver on a walking suite, before any scene runs.

    Raises:
        ValueError: One line naming the agent's task and the suite's.
    """
    if facts.task != config.task:
        raise ValueError(task_mismatch(facts.name, facts.task, config))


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


def _execute(workers: _Workers, plan: _Plan, store, progress) -> None:
    """Run the plan's scenes on the chosen backend, committing each row as it arrives."""
    execution, identity, todo = plan.execution, plan.identity, plan.todo
    tasks = [Task(tuple(todo[i : i + execution.batch_size])) for i in range(0, len(todo), execution.batch_size)]
    total, finished = plan.kept + len(todo), [plan.kept]

    def sink(rows: list[SceneRow]) -> None:
        for row in rows:
            if row.scene_id in plan.rerun:
                store.replace(row)
                finished[0] += 1
            else:
                finished[0] += store.put(row)
        if progress is not None:
            progress(finished[0], total)

    if progress is not None:
        progress(finished[0], total)
    if not tasks:
        return
    if workers.timed_out:
        why = f"the agent was not built within {identity.config.step_timeout:g} s (step timeout); its worker was ended"
        sink([row for task in tasks for row in lost_rows(identity, plan.suite, task, why, outcome="timeout")])
    elif execution.backend == "ray":
        _ray(identity, plan.suite, tasks, plan.run_dir, execution, sink)
    elif workers.pool is not None:  # isolated workers
        from metis_eval.runs.pool import local_pool

        local_pool(workers.pool, identity, plan.suite, tasks, execution, sink)
    else:
        with contextlib.redirect_stdout(sys.stderr):
            _in_process(workers.agent, identity, plan.suite, tasks, plan.run_dir, sink)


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
