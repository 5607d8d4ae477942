"""Run every cell of a leaderboard (each resumable on its own) and write the reports."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from metis_eval.leaderboard.config import Leaderboard
from metis_eval.leaderboard.report import write_reports
from metis_eval.recording.recorder import safe_name
from metis_eval.runs.execute import run
from metis_eval.runs.summary import bootstrap_ci

CellProgress = Callable[[str, int, int], None]


def entry_dir(board: Leaderboard, entry_name: str) -> Path:
    """An entry's run directory (its name sanitised, so it cannot leave ``board.out``)."""
    return board.out / safe_name(entry_name)


def run_leaderboard(board: Leaderboard, progress: CellProgress | None = None) -> tuple[list[dict[str, Any]], dict]:
    """Score every cell into ``board.out/<entry>/`` and write the reports.

    Args:
        progress: Called with (cell label, scenes done, scenes total).

    Returns:
        (cells as JSON data, report paths).
    """
    cells = []
    for entry, suite, mode, config in board.cells():
        label = f"{entry.name} / {suite} / {mode}"
        report = (lambda done, total, label=label: progress(label, done, total)) if progress else None
        result = run(config, board.execution, entry_dir(board, entry.name), progress=report)
        cells.append(
            {
                "entry": entry.name,
                "agent": result.agent_name,
                "options": dict(entry.options),
                "checkpoint": entry.checkpoint,
                "suite": suite,
                "mode": mode,
                "traffic": config.traffic,
                "protocol": config.protocol,
                "label": config.label,
                "oracle": result.oracle,
                "note": entry.note,
                "config_hash": result.config_hash,
                "summary": result.summary,
                "ci": bootstrap_ci(
                    [r.epdms for r in result.rows] + [0.0] * (result.summary["num_scenes"] - len(result.rows))
                ),
            }
        )
    return cells, write_reports(board.out, board.name, cells)
