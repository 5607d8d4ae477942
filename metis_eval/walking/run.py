"""Walking runs: an agent on a walking suite, open or closed loop, and the CityWalker table.

``metis-eval score --suite citywalk-mini --agent straight_to_target`` and ``metis-eval
leaderboard`` on walking suites come here. Open loop is CityWalker's protocol (the leaderboard's
``pseudo`` mode); closed loop walks every scene. A scene whose agent raises is not dropped: it
is named in the results, its open-loop samples count as standing still (zero waypoints, never
"arrived") and its closed-loop walk as neither arrived nor safe.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from metis_eval.walking import evaluate as ev
from metis_eval.walking.record import record_walk
from metrics.citywalk import CATEGORIES, CityWalkTable, aggregate
from scenarios.scenario import Scenario
from scenarios.suites import load_suite, suite_spec
from scenarios.walking import samples as smp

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


@dataclasses.dataclass(frozen=True)
class WalkScore:
    """One agent on one walking suite in one mode.

    Attributes:
        agent: The agent's name; suite, mode as run.
        num_scenes: Scenes walked (failed ones included).
        failed: (scene id, error) for every scene whose agent raised.
        table: The CityWalker table (open loop), else None.
        closed: Rates over scenes (closed loop), else None.
        scenes: Per-scene results, JSON-ready.
    """

    agent: str
    suite: str
    mode: str
    num_scenes: int
    failed: tuple[tuple[str, str], ...]
    table: CityWalkTable | None
    closed: dict[str, float] | None
    scenes: tuple[dict[str, Any], ...]


def _standing_still(scenario: Scenario) -> ev.OpenLoopScene:
    samples = smp.walk_samples(scenario)
    return ev.OpenLoopScene(
        scenario.id,
        np.array([s.step for s in samples]),
        np.zeros((len(samples), smp.NUM_WAYPOINTS, 2)),
        np.array([s.waypoints for s in samples]),
        np.zeros(len(samples), dtype=bool),
        np.array([s.arrived for s in samples], dtype=bool),
        np.array([s.categories for s in samples], dtype=bool),
    )


def score_walking(
    agent,
    suite: str,
    mode: str,
    root=None,
    num_scenes: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    recordings: Path | None = None,
    header: dict[str, Any] | None = None,
) -> WalkScore:
    """Score ``agent`` (a built walking agent) on every scene of a walking suite.

    Args:
        agent: The walker.
        suite: A walking suite; mode ``open-loop`` (or ``pseudo``) or ``closed-loop``.
        root: Where generated suites live.
        num_scenes: Only the first scenes.
        progress: Called with (done, total) after each scene.
        recordings: Write one MCAP per walked scene here (None: none).
        header: Extra fields for the recordings' header (agent options, checkpoint digest).
    """
    mode = walk_mode(mode)
    if getattr(agent, "task", "drive") != "walk":
        raise ValueError(f"agent {agent.name} drives; suite {suite} is a walking suite (try straight_to_target)")
    loaded = load_suite(suite, root)
    ids = loaded.scene_ids[:num_scenes] if num_scenes else loaded.scene_ids
    results, failed = [], []
    for k, scene_id in enumerate(ids):
        scenario = loaded.load(scene_id)  # one scene in memory at a time
        try:
            result = (
                ev.open_loop_scene(agent, scenario) if mode == "open-loop" else ev.closed_loop_scene(agent, scenario)
            )
        except Exception as err:  # a raising agent fails its scene, named; the run goes on
            failed.append((scenario.id, f"{type(err).__name__}: {err}"))
            results.append(_standing_still(scenario) if mode == "open-loop" else None)
        else:
            results.append(result)
            if recordings is not None:
                record_walk(recordings, scenario, {"agent": agent.name, "suite": suite, **(header or {})}, result)
        if progress:
            progress(k + 1, len(ids))
    return _score(agent.name, suite, mode, ids, results, tuple(failed))


def _score(name, suite, mode, ids, results, failed) -> WalkScore:
    if mode == "open-loop":
        table = aggregate(ev.pooled(results))
        rows = tuple(_open_row(r) for r in results)
        return WalkScore(name, suite, mode, len(ids), failed, table, None, rows)
    rows = tuple(_closed_row(i, r) for i, r in zip(ids, results, strict=True))
    return WalkScore(name, suite, mode, len(ids), failed, None, _closed_rates(rows), rows)


def _open_row(scene: ev.OpenLoopScene) -> dict[str, Any]:
    samples = ev.pooled([scene])
    return {
        "scene_id": scene.scene_id,
        "steps": scene.steps.tolist(),
        "l2": samples.l2.round(4).tolist(),
        "maoe": [None if math.isnan(v) else round(float(v), 3) for v in samples.maoe],
        "predicted": scene.predicted.round(4).tolist(),
    }


EVENTS = (
    "person_collision_step",
    "vehicle_collision_step",
    "obstacle_collision_step",
    "off_walkable_step",
    "red_crossing_step",
)


def _closed_row(scene_id: str, walk: ev.ClosedLoopWalk | None) -> dict[str, Any]:
    if walk is None:
        return {"scene_id": scene_id, "failed": True, "arrived": False, "safe": False, "success": False}
    outcome = walk.outcome
    return {
        "scene_id": scene_id,
        "failed": False,
        "arrived": outcome.arrived,
        "safe": outcome.safe,
        "success": outcome.success,
        **{name: getattr(outcome, name) for name in ("arrival_step", *EVENTS)},
        "final_distance_m": round(outcome.final_distance_m, 3),
    }


def _closed_rates(rows: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Fractions of scenes (a failed scene arrives at nothing and is not safe)."""

    def rate(test) -> float:
        return float(np.mean([bool(test(r)) for r in rows]))

    rates = {"success": rate(lambda r: r["success"]), "arrived": rate(lambda r: r["arrived"])}
    for name in EVENTS:
        rates[name.removesuffix("_step")] = rate(lambda r, n=name: r.get("failed") or r.get(n) is not None)
    walked = [r["final_distance_m"] for r in rows if not r.get("failed")]
    rates["final_distance_m"] = float(np.mean(walked)) if walked else math.nan
    return rates


def write_score(score: WalkScore, out: Path) -> Path:
    """``walk_score.json``: the summary and every scene's result (deterministic: no timestamps)."""
    out.mkdir(parents=True, exist_ok=True)
    summary = dataclasses.asdict(score)
    path = out / "walk_score.json"
    path.write_text(json.dumps(summary, indent=1, default=_plain, allow_nan=True) + "\n")
    return path


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot write a {type(value).__name__}")


# ---- tables ----------------------------------------------------------------------------------


def _number(value: float, digits: int) -> str:
    return "\u2013" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def citywalk_markdown(rows: Sequence[tuple[str, CityWalkTable]]) -> str:
    """The paper's CityWalker table: a row pair (L2, MAOE) per method; the share of samples per category."""
    share = rows[0][1].share
    head = ["method", "metric", *[c.capitalize() if c in CATEGORIES else c for c in PAPER_COLUMNS]]
    shares = ["", "samples", "", *[f"{100 * share[c]:.0f}%" for c in CATEGORIES], "100%"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head), "| " + " | ".join(shares) + " |"]
    for name, table in rows:
        lines.append("| " + " | ".join([name, "L2 (m)", *[_number(table.l2[c], 2) for c in PAPER_COLUMNS]]) + " |")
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
        lines.append("| " + " | ".join([name, *cells, _number(rates["final_distance_m"], 2)]) + " |")
    return "\n".join(lines) + "\n"


def score_markdown(score: WalkScore) -> str:
    """One run's table (the CLI's output)."""
    title = f"{score.agent} on {score.suite} ({score.mode}, {score.num_scenes} scenes)"
    body = (
        citywalk_markdown([(score.agent, score.table)])
        if score.table
        else closed_markdown([(score.agent, score.closed)])
    )
    extra = ""
    if score.table is not None:
        steps = ", ".join(_number(v, 1) for v in score.table.aoe_per_step)
        extra = f"\nAOE per step (deg): {steps}; arrival accuracy {_number(100 * score.table.arrival_accuracy, 1)}%\n"
    failed = "".join(f"\nfailed: {scene} ({error})" for scene, error in score.failed)
    return f"## {title}\n\n{body}{extra}{failed}\n"
