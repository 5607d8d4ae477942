"""Run every cell of a leaderboard (each resumable on its own) and write the reports."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from metis_eval.leaderboard.config import Entry, Leaderboard
from metis_eval.leaderboard.report import write_reports
from metis_eval.runs.config import ScoreConfig
from metis_eval.runs.execute import AgentBuildError, run, task_mismatch
from metis_eval.runs.summary import bootstrap_ci

CellProgress = Callable[[str, int, int], None]


class EntryError(RuntimeError):
    """An entry's agent could not be built (in its first worker, before any of its scenes ran).

    Attributes:
        entry: The entry.
        config: The cell's config (agent, checkpoint, options).
        cause: What building the agent raised.
    """

    def __init__(self, entry: Entry, config: ScoreConfig, cause: Exception) -> None:
        super().__init__(f"entry {entry.name!r}: {cause}")
        self.entry, self.config, self.cause = entry, config, cause


def run_cell(board: Leaderboard, entry: Entry, config: ScoreConfig, **kwargs):
    """A cell's run (its agent built in its workers); a bad entry is named as such.

    Raises:
        EntryError: Whatever building the agent raised (a refused option, a bad checkpoint), with the entry.
    """
    try:
        return run(config, board.execution, entry_dir(board, entry.name), **kwargs)
    except AgentBuildError as err:
        raise EntryError(entry, config, err.cause) from err


def entry_dir(board: Leaderboard, entry_name: str) -> Path:
    """An entry's run directory (its name sanitised, so it cannot leave ``board.out``)."""
    return board.entry_dir(entry_name)


def check_tasks(board: Leaderboard) -> None:
    """Refuse, before any cell runs, an entry whose agent walks on driving suites or drives on walking ones.

    Raises:
        EntryError: The first such entry, with the agent's task and the suite's in one line.
    """
    from agents.registry import describe_agent

    for entry, _, _, config in board.cells():
        try:
            task = describe_agent(config.agent, imports=False).task
        except (KeyError, ValueError, OSError, ImportError):  # an unknown agent fails when its cell builds it
            continue
        if task != config.task:
            raise EntryError(entry, config, ValueError(task_mismatch(config.agent, task, config)))


def cell_interval(config: ScoreConfig, result) -> tuple[float, float] | None:
    """The 95% bootstrap interval over scenes of a cell's headline (a scene not scored counts 0).

    EPDMS for driving, the success rate for closed-loop walks; None for CityWalker's open loop,
    whose metrics pool samples rather than scenes.
    """
    missing = [0.0] * (result.summary["num_scenes"] - len(result.rows))
    if config.task == "drive":
        return bootstrap_ci([r.epdms for r in result.rows] + missing)
    if config.mode == "closed-loop":
        return bootstrap_ci([float(r.outcome == "scored" and r.details["success"]) for r in result.rows] + missing)
    return None


def run_leaderboard(
    board: Leaderboard, progress: CellProgress | None = None, *, retry_failed: bool = False
) -> tuple[list[dict[str, Any]], dict]:
    """Score every cell into ``board.out/<entry>/`` and write the reports.

    Args:
        progress: Called with (cell label, scenes done, scenes total).
        retry_failed: On resume, rerun every failed scene of every cell (see ``runs.execute.run``).

    Returns:
        (cells as JSON data, report paths).
    """
    check_tasks(board)
    if board.execution.backend == "local" and board.execution.isolate:
        from metis_eval.runs.pool import worker_context

        worker_context(config for *_, config in board.cells())  # one fork server, preloaded for every cell
    cells = []
    for entry, suite, mode, config in board.cells():
        label = f"{entry.name} / {suite} / {mode}"
        report = (lambda done, total, label=label: progress(label, done, total)) if progress else None
        result = run_cell(board, entry, config, progress=report, retry_failed=retry_failed)
        cells.append(
            {
                "entry": entry.name,
                "agent": result.agent_name,
                "options": dict(entry.options),
                "checkpoint": entry.checkpoint,
                "suite": suite,
                "task": config.task,
                "mode": config.mode,
                "traffic": config.traffic,
                "protocol": config.protocol,
                "label": config.label,
                "oracle": result.oracle,
                "note": entry.note,
                "config_hash": result.config_hash,
                "summary": result.summary,
                "ci": cell_interval(config, result),
            }
        )
    return cells, write_reports(board.out, board.name, cells)
