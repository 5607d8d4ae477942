"""The ablation's tables: each variant's EPDMS and its paired difference from the default, beside the paper's."""

from __future__ import annotations

import json
from typing import Any

from metis_eval.ablation.config import Ablation, Row


def _pct(value: float) -> str:
    return f"{round(100 * value, 1) + 0.0:.1f}"  # + 0.0: never print "-0.0"


def _signed(value: float) -> str:
    return f"{round(100 * value, 1) + 0.0:+.1f}"


def _score(cell: dict[str, Any]) -> str:
    low, high = cell["ci"]
    return f"{_pct(cell['summary']['epdms'])} [{_pct(low)}, {_pct(high)}]"


def _delta(row: dict[str, Any], default: bool) -> str:
    if default:
        return "(reference)"
    low, high = row["ci95"]
    return f"{_signed(row['difference'])} [{_signed(low)}, {_signed(high)}]"


def _minutes(seconds: float | None) -> str:
    return "" if seconds is None else f"{seconds / 60:.1f}"


def _loss(value: float | None) -> str:
    return "" if value is None else f"{value:.3f}"


def _changes(ablation: Ablation, row: Row) -> str:
    if not row.primary:
        return f"steps {row.steps}"
    return ", ".join(row.variant.changes(ablation.default)) or "the default"


def _plural(count: int, word: str) -> str:
    return f"{count} {word}" + ("" if count == 1 else "s")


def suite_table(ablation: Ablation, suite: str, cells, differences, trained) -> list[str]:
    """The markdown table of one suite: a row per entry, EPDMS and the paired difference per mode."""
    modes = ablation.score.modes
    by_key = {(c["entry"], c["mode"]): c for c in cells if c["suite"] == suite}
    deltas = {(d["entry"], d["mode"]): d for d in differences if d["suite"] == suite}
    head = ["entry", "changes"]
    head += [col for mode in modes for col in (f"{mode} EPDMS [95% CI]", f"{mode} vs default [95% CI]")]
    head += ["paper (navtest EPDMS)", "train min", "action loss", "video loss"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in ablation.rows():
        record = trained.get(row.variant.name, {}) if row.primary else {}
        cols = [row.name, _changes(ablation, row)]
        reference = row.primary and row.variant == ablation.default
        for mode in modes:
            cols += [_score(by_key[(row.name, mode)]), _delta(deltas[(row.name, mode)], reference)]
        cols += [row.variant.paper if row.primary else "", _minutes(record.get("wall_time_s"))]
        cols += [_loss(record.get("final_action_loss")), _loss(record.get("final_video_loss"))]
        lines.append("| " + " | ".join(cols) + " |")
    return lines


def markdown(ablation: Ablation, cells, differences, trained) -> str:
    """The whole report: the budget, a table per suite, how the intervals were made."""
    budget, score = ablation.train, ablation.score
    scenes = f"the first {score.num_scenes} scenes" if score.num_scenes else "every scene"
    lines = [
        f"# {ablation.name}",
        "",
        f"Training budget, the same for every variant: `{budget.suite}`"
        + (f" (first {budget.num_scenes} scenes)" if budget.num_scenes else "")
        + f", {_plural(budget.codec_steps, 'codec step')} then {_plural(budget.steps, 'MoT step')} at batch "
        f"{budget.batch_size}, seed {budget.seed}. Scored at {_plural(score.steps, 'denoising step')} on {scenes} of "
        f"{', '.join(score.suites)}; values x 100.",
        "",
    ]
    for suite in score.suites:
        lines += [f"## {suite}", "", *suite_table(ablation, suite, cells, differences, trained), ""]
    lines += [
        "Intervals: 95% percentile bootstrap over scenes (1000 resamples, seed 0); the difference "
        "from the default is a paired bootstrap of the per-scene EPDMS differences. A failed scene "
        "counts 0. Every sub-score of every cell: scores/leaderboard.md.",
        "",
    ]
    if ablation.note:
        lines += [ablation.note, ""]
    return "\n".join(lines)


def write_tables(ablation: Ablation, cells, differences, trained) -> dict[str, Any]:
    """Write ``ablation.md`` and ``ablation.json`` under the ablation's out; returns the JSON data."""
    data = {
        "name": ablation.name,
        "config": str(ablation.source),
        "quick": ablation.quick,
        "train": vars(ablation.train),
        "score": vars(ablation.score),
        "trained": trained,
        "cells": [{k: c[k] for k in ("entry", "suite", "mode", "config_hash", "ci", "summary")} for c in cells],
        "differences": differences,
    }
    ablation.out.mkdir(parents=True, exist_ok=True)
    (ablation.out / "ablation.json").write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    (ablation.out / "ablation.md").write_text(markdown(ablation, cells, differences, trained))
    return data
