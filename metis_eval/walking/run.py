"""Walking runs in the library, and the walking tables: CityWalker's (open loop) and the walking rates.

``metis-eval score`` and ``metis-eval leaderboard`` on walking suites run through the same run
machinery as driving (:mod:`metis_eval.runs`: workers, deadline, results store); this module
holds the modes, an in-process :func:`score_walking` for notebooks and tests, and the markdown
tables every walking output prints. Open loop is CityWalker's protocol (``pseudo`` is its other
name); closed loop walks every scene. A scene whose agent fails is not dropped: it is named, its
open-loop samples count as standing still (zero waypoints, never "arrived") and its closed-loop
walk as neither arrived nor safe.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from metis_eval.rollout.results import SceneResult
from metis_eval.text import printable
from metis_eval.walking.rollout import WalkOptions, walk_scenes
from metis_eval.walking.summary import summarize_walks
from metrics.citywalk import CATEGORIES, CityWalkTable
from scenarios.suites import load_suite, suite_spec

MODES = ("open-loop", "closed-loop")
PAPER_COLUMNS = ("Mean", "turn", "crossing", "detour", "proximity", "crowd", "other", "All")
"""The Metis paper's CityWalker table, left to right."""


def walk_mode(mode: str) -> str:
    """``open-loop`` or ``closed-loop``; the driving name ``pseudo`` means open loop here.

    Raises:
        ValueError: any other mode.
    """
    mode = "open-loop" if mode == "pseudo" else mode
    if mode not in MODES:
        raise ValueError(f"walking suites are scored open-loop (or 'pseudo') or closed-loop, not {mode!r}")
    return mode


def is_walking_suite(name: str) -> bool:
    """Whether ``name`` is a registered walking suite."""
    try:
        return suite_spec(name).task == "walk"
    except KeyError:
        return False


def score_walking(
    agent, suite: str, mode: str, root=None, num_scenes: int | None = None, step_timeout: float | None = None
) -> tuple[dict[str, Any], list[SceneResult]]:
    """Walk ``agent`` over a walking suite in this process: the run's summary and every scene's result.

    The library's way to score a walker (notebooks, tests); ``metis-eval score`` runs the same
    walks (:func:`metis_eval.walking.rollout.walk_scenes`) in isolated workers with a results store.

    Args:
        agent (agents.walking.BaseWalkAgent): A built walker.
        suite: A walking suite; mode ``open-loop`` (or ``pseudo``) or ``closed-loop``.
        root (str | os.PathLike | None): Where generated suites live.
        num_scenes: Only the first scenes.
        step_timeout: Seconds one agent call may take (None: no limit; in-process, a cooperative bound).

    Raises:
        ValueError: A driving agent, or a mode walks do not have.
    """
    mode = walk_mode(mode)
    if getattr(agent, "task", "drive") != "walk":
        raise ValueError(f"agent {agent.name} drives; suite {suite} is a walking suite (try straight_to_target)")
    loaded = load_suite(suite, root)
    ids = loaded.scene_ids[:num_scenes] if num_scenes else loaded.scene_ids
    options = WalkOptions(mode=mode, step_timeout=step_timeout)
    results = [walk_scenes(agent, [loaded.load(scene_id)], options)[0] for scene_id in ids]  # one scene in memory
    return summarize_walks(results, mode=mode), results


# ---- tables ----------------------------------------------------------------------------------


def _number(value: float, digits: int) -> str:
    return "\u2013" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def citywalk_markdown(rows: Sequence[tuple[str, CityWalkTable]]) -> str:
    """The paper's CityWalker table: a row pair (L2, MAOE) per method; the share of samples per category."""
    share = rows[0][1].share
    head = ["method", "metric", *[c.capitalize() if c in CATEGORIES else c for c in PAPER_COLUMNS]]
    shares = ["", "samples", "", *[f"{100 * share[c]:.0f}%" for c in CATEGORIES], "100%"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head), "| " + " | ".join(shares) + " |"]
    for name, table in rows:  # a method's name is data (an agent's own name): printed, never obeyed
        lines.append(
            "| " + " | ".join([printable(name), "L2 (m)", *[_number(table.l2[c], 2) for c in PAPER_COLUMNS]]) + " |"
        )
        lines.append("| " + " | ".join(["", "MAOE (deg)", *[_number(table.maoe[c], 1) for c in PAPER_COLUMNS]]) + " |")
    return "\n".join(lines) + "\n"


CLOSED_COLUMNS = (
    ("success", "success"),
    ("arrived", "arrived"),
    ("person_collision", "hit a person"),
    ("vehicle_collision", "hit a vehicle"),
    ("obstacle_collision", "hit an obstacle"),
    ("off_walkable", "off the walkable area"),
    ("red_crossing", "crossed on red"),
)


def closed_markdown(rows: Sequence[tuple[str, dict[str, float]]]) -> str:
    """Closed-loop walking: percentages of scenes, and the mean final distance to the target."""
    head = ["method", *[label for _, label in CLOSED_COLUMNS], "final distance (m)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, rates in rows:
        cells = [f"{100 * rates[key]:.1f}" for key, _ in CLOSED_COLUMNS]
        lines.append("| " + " | ".join([printable(name), *cells, _number(rates["final_distance_m"], 2)]) + " |")
    return "\n".join(lines) + "\n"


def summary_markdown(name: str, summary: dict[str, Any]) -> str:
    """A walking run's table from its summary (``metis_eval.walking.summary``): CityWalker's or the rates."""
    from metis_eval.walking.summary import citywalk_table

    if summary["mode"] == "closed-loop":
        return closed_markdown([(name, summary["rates"])])
    if summary["citywalk"] is None:
        return "no sample was walked\n"
    table = citywalk_table(summary["citywalk"])
    steps = ", ".join(_number(v, 1) for v in table.aoe_per_step)
    accuracy = _number(100 * table.arrival_accuracy, 1)
    return f"{citywalk_markdown([(name, table)])}\nAOE per step (deg): {steps}; arrival accuracy {accuracy}%\n"
