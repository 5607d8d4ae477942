"""A walking run's headline from its rows: CityWalker's table (open loop) or the walking rates (closed loop).

Every scene counts. An open-loop scene whose agent failed counts as standing still at each of its
samples (its row keeps them), a closed-loop one as arrived at nothing and safe nowhere; a scene
that could not even be read has no samples and lowers the coverage, named in ``failed`` (its
id and error with control characters escaped, :func:`metis_eval.text.printable`). Values
are fractions (rates) and metres/degrees (CityWalker); an empty category is ``None``, never NaN,
so the JSON parses with any strict reader.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from metis_eval.rollout.results import OUTCOMES
from metis_eval.text import printable
from metis_eval.walking import evaluate as ev
from metis_eval.walking.rollout import CLOSED_EVENTS, open_scene
from metrics.citywalk import CityWalkTable, aggregate

RATES = ("success", "arrived", *(name.removesuffix("_step") for name in CLOSED_EVENTS))


def _strict(value: Any) -> Any:
    """NaN -> None, recursively (strict JSON)."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    return value


def table_data(table: CityWalkTable) -> dict[str, Any]:
    """CityWalker's table as JSON data."""
    return _strict(
        {
            "l2": dict(table.l2),
            "maoe": dict(table.maoe),
            "aoe_per_step": list(table.aoe_per_step),
            "arrival_accuracy": table.arrival_accuracy,
            "share": dict(table.share),
            "num_samples": table.num_samples,
        }
    )


def citywalk_table(data: dict[str, Any]) -> CityWalkTable:
    """The table back from :func:`table_data` (None -> NaN, for the tables' dashes)."""

    def nan(values: dict) -> dict:
        return {k: math.nan if v is None else v for k, v in values.items()}

    return CityWalkTable(
        l2=nan(data["l2"]),
        maoe=nan(data["maoe"]),
        aoe_per_step=tuple(math.nan if v is None else v for v in data["aoe_per_step"]),
        arrival_accuracy=math.nan if data["arrival_accuracy"] is None else data["arrival_accuracy"],
        share=data["share"],
        num_samples=data["num_samples"],
    )


def summarize_walks(rows: Sequence, *, mode: str, expected: int | None = None) -> dict[str, Any]:
    """The run's headline (see the module docstring)."""
    num = max(len(rows), expected or 0)
    outcomes = Counter({name: 0 for name in OUTCOMES})
    outcomes.update(r.outcome for r in rows)
    if num > len(rows):
        outcomes["missing"] = num - len(rows)
    summary: dict[str, Any] = {
        "task": "walk",
        "mode": mode,
        "num_scenes": num,
        "coverage": sum(r.outcome == "scored" for r in rows) / num if num else 0.0,
        "outcomes": dict(outcomes),
        "failed": [
            {"scene_id": printable(r.scene_id), "outcome": r.outcome, "error": printable(r.error)}
            for r in rows
            if r.outcome != "scored"
        ],
    }
    if mode == "open-loop":
        scenes = [open_scene(r.scene_id, r.details) for r in rows if r.details.get("steps")]
        summary["citywalk"] = table_data(aggregate(ev.pooled(scenes))) if scenes else None
    else:
        summary["rates"] = _rates(rows, num)
    return _strict(summary)


def _rates(rows: Sequence, num: int) -> dict[str, float | None]:
    """Fractions of scenes; a failed or missing scene arrives at nothing and has every event."""
    walked = [r.details for r in rows if r.outcome == "scored"]
    rates = {
        "success": sum(bool(d["success"]) for d in walked) / num if num else 0.0,
        "arrived": sum(bool(d["arrived"]) for d in walked) / num if num else 0.0,
    }
    for name in CLOSED_EVENTS:
        happened = sum(d[name] is not None for d in walked) + (num - len(walked))
        rates[name.removesuffix("_step")] = happened / num if num else 0.0
    distances = [d["final_distance_m"] for d in walked]
    rates["final_distance_m"] = float(np.mean(distances)) if distances else None
    return rates
