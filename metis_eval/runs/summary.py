"""Headline numbers of a run from its rows: every scene counts, a failed scene is 0.

Values are fractions in [0, 1]; tables print them times 100, as the paper does.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from metis_eval.rollout import HEADLINE, OUTCOMES
from metis_eval.runs.store import SceneRow
from metis_eval.text import printable


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if len(values) else 0.0


def summarize(rows: Sequence[SceneRow], *, expected: int | None = None) -> dict[str, Any]:
    """The run's headline.

    Args:
        rows: The run's rows.
        expected: Scenes the run should have (missing ones count as 0 and lower coverage).

    Returns:
        ``epdms``, ``pdms``, ``coverage``, ``num_scenes``, ``outcomes`` (count per typed outcome),
        ``subscores`` (means over all scenes, failed = 0), ``stages`` (mean EPDMS per stage over
        scored scenes), ``by_type`` (EPDMS and count per scenario type) and ``failed`` (id,
        outcome and error of every scene that did not score; the id and error are data, so their
        control characters are written as escapes, :func:`metis_eval.text.printable`: every table,
        report and error line made from the summary prints them safely).
    """
    num = max(len(rows), expected or 0)
    scored = [r for r in rows if r.outcome == "scored"]
    outcomes = Counter({name: 0 for name in OUTCOMES})
    outcomes.update(r.outcome for r in rows)
    if num > len(rows):
        outcomes["missing"] = num - len(rows)
    total = lambda values: float(np.sum(values)) / num if num else 0.0  # noqa: E731 - failed scenes add 0
    by_type: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        by_type[r.scenario_type].append(r.epdms)
    stages = defaultdict(list)
    for r in scored:
        for s in r.stages:
            stages[str(s["stage"])].append(s["epdms"])
    return {
        "epdms": total([r.epdms for r in rows]),
        "pdms": total([r.pdms for r in rows]),
        "coverage": len(scored) / num if num else 0.0,
        "num_scenes": num,
        "outcomes": dict(outcomes),
        "subscores": {k: total([r.subscores.get(k, 0.0) for r in scored]) for k in HEADLINE},
        "stages": {k: _mean(v) for k, v in sorted(stages.items())},
        "by_type": {k: {"epdms": _mean(v), "num_scenes": len(v)} for k, v in sorted(by_type.items())},
        "failed": [
            {"scene_id": printable(r.scene_id), "outcome": r.outcome, "error": printable(r.error)}
            for r in rows
            if r.outcome != "scored"
        ],
    }


def bootstrap_ci(values: Sequence[float], *, samples: int = 1000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean (scenes resampled with replacement, seeded)."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        return 0.0, 0.0
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, values.size, size=(samples, values.size))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high)


def paired_difference(a: Mapping[str, float], b: Mapping[str, float], *, expected: int = 0) -> dict[str, Any]:
    """Mean per-scene difference ``a - b`` of two runs on the same scenes, with its 95% bootstrap interval.

    Scenes are paired by id; a scene missing from one run counts 0 there (as in every headline),
    and scenes missing from both (up to ``expected``) count 0 in both. The interval resamples
    the scenes' differences (:func:`bootstrap_ci`), which keeps the pairing: it is far narrower
    than the two runs' own intervals when the runs move together from scene to scene.

    Returns:
        ``difference`` (mean of a - b), ``ci95`` ([low, high]) and ``num_scenes``.
    """
    scenes = sorted(set(a) | set(b))
    diff = np.array([a.get(s, 0.0) - b.get(s, 0.0) for s in scenes] + [0.0] * max(0, expected - len(scenes)))
    low, high = bootstrap_ci(diff)
    return {"difference": float(diff.mean()) if diff.size else 0.0, "ci95": [low, high], "num_scenes": int(diff.size)}
