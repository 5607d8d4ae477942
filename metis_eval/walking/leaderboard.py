"""Walking leaderboards: ``metis-eval leaderboard`` on a config whose suites are walking suites.

The config is the driving leaderboard's TOML (entries, suites, modes, ``num_scenes``,
``record``); ``pseudo`` means CityWalker's open loop. Every cell (entry x suite x mode) is
scored by :func:`metis_eval.walking.run.score_walking` into ``<out>/<entry>/<suite>.<mode>/``
(``walk_score.json`` and, with ``record``, one MCAP per scene), and the report is written as
``leaderboard.md`` (the paper's CityWalker table for open loop, rates for closed loop) and
``leaderboard.json``. Cells are not resumed: a walking cell takes seconds to minutes, and a
rerun scores every cell again.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from metis_eval.leaderboard.config import Leaderboard, LeaderboardConfigError
from metis_eval.leaderboard.run import EntryError, build_agent
from metis_eval.walking.run import (
    WalkScore,
    citywalk_markdown,
    closed_markdown,
    is_walking_suite,
    score_walking,
    walk_mode,
    write_score,
)


def is_walking_board(board: Leaderboard, path: Path) -> bool:
    """Whether every suite of ``board`` is a walking suite.

    Raises:
        LeaderboardConfigError: Walking and driving suites mixed in one config.
    """
    walking = [is_walking_suite(s) for s in board.suites]
    if any(walking) and not all(walking):
        kinds = ", ".join(f"{s} ({'walk' if w else 'drive'})" for s, w in zip(board.suites, walking, strict=True))
        raise LeaderboardConfigError(f"{path}: suites: expected all driving or all walking suites, found {kinds}")
    return all(walking)


def run_walk_leaderboard(
    board: Leaderboard, progress: Callable[[str, int, int], None] | None = None
) -> tuple[list[dict[str, Any]], dict[str, Path]]:
    """Score every cell and write the reports.

    Returns:
        (cells as JSON data, report paths).

    Raises:
        EntryError: An entry whose agent cannot be built, or that drives instead of walking.
    """
    cells = []
    agents = {}
    for entry, _, _, config in board.cells():  # every entry checked before any cell runs
        if entry.name not in agents:
            agents[entry.name] = _walker(board, entry, config)
    for entry, suite, mode, _ in board.cells():
        agent = agents[entry.name]
        agent.reset({"scene_id": "", "mode": ""})
        walk = walk_mode(mode)
        cell_dir = board.entry_dir(entry.name) / f"{suite}.{walk}"
        label = f"{entry.name} / {suite} / {walk}"
        report = (lambda done, total, label=label: progress(label, done, total)) if progress else None
        header = {"agent_options": {k: str(v) for k, v in entry.options}}
        if getattr(agent, "checkpoint_sha256", None):
            header["checkpoint_sha256"] = agent.checkpoint_sha256
        recordings = cell_dir / "recordings" if board.record else None
        where = dict(root=board.root, num_scenes=board.num_scenes, recordings=recordings, header=header)
        score = score_walking(agent, suite, walk, progress=report, **where)
        write_score(score, cell_dir)
        cells.append({"entry": entry.name, "note": entry.note, "checkpoint": entry.checkpoint, "score": score})
    paths = write_walk_reports(board, cells)
    return json.loads(paths["json"].read_text())["cells"], paths


def _walker(board: Leaderboard, entry, config):
    agent = build_agent(board, entry, config)
    if getattr(agent, "task", "drive") != "walk":
        cause = ValueError(f"agent {config.agent} drives; walking suites need a walker (e.g. straight_to_target)")
        raise EntryError(entry, config, cause)
    return agent


def _json_cell(cell: dict[str, Any]) -> dict[str, Any]:
    score: WalkScore = cell["score"]
    data = dataclasses.asdict(score)
    data.pop("scenes")
    return {**{k: v for k, v in cell.items() if k != "score"}, **data}


def walk_markdown(board: Leaderboard, cells: list[dict[str, Any]]) -> str:
    """The leaderboard as markdown: per suite, the open-loop CityWalker table and the closed-loop rates."""
    parts = [f"# {board.name}\n"]
    for suite in board.suites:
        for mode in ("open-loop", "closed-loop"):
            rows = [(c["entry"], c["score"]) for c in cells if c["score"].suite == suite and c["score"].mode == mode]
            if not rows:
                continue
            count = rows[0][1].num_scenes
            parts.append(f"\n## {suite}, {mode} ({count} scenes)\n\n")
            if mode == "open-loop":
                parts.append(citywalk_markdown([(name, s.table) for name, s in rows]))
            else:
                parts.append(closed_markdown([(name, s.closed) for name, s in rows]))
            failed = [f"{name}: {scene} ({error})" for name, s in rows for scene, error in s.failed]
            parts += [f"\nfailed (counted as standing still / not arrived): {line}\n" for line in failed]
    notes = [f"\n{c['entry']}: {c['note']}\n" for c in _unique_entries(cells) if c["note"]]
    return "".join(parts + notes)


def _unique_entries(cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    seen, out = set(), []
    for cell in cells:
        if cell["entry"] not in seen:
            seen.add(cell["entry"])
            out.append(cell)
    return out


def write_walk_reports(board: Leaderboard, cells: list[dict[str, Any]]) -> dict[str, Path]:
    """``leaderboard.md`` and ``leaderboard.json`` in ``board.out``."""
    board.out.mkdir(parents=True, exist_ok=True)
    md = board.out / "leaderboard.md"
    md.write_text(walk_markdown(board, cells))
    data = board.out / "leaderboard.json"
    data.write_text(json.dumps({"name": board.name, "cells": [_json_cell(c) for c in cells]}, indent=1) + "\n")
    return {"md": md, "json": data}
