"""Each stage's own sub-scores in a two-stage run, overall and per scene type.

A closed-loop (or two-stage pseudo) run's headline multiplies stage 1 by stage 2 and its
headline sub-scores are stage 1's; this prints, for every stage, the mean over scenes of the
stage's EPDMS and of each of its sub-scores (values x 100), then the last stage's EPDMS per
scene type. A scene that did not score counts 0 in every column, as in every headline.

Usage:
    python benchmarks/stage_scores.py runs/navtest-cl-metis [--mode closed-loop]
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import numpy as np

from metis_eval.runs.store import DB_NAME, ResultStore, SceneRow

COLUMNS = ("epdms", "nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")


def stage_values(row: SceneRow, stage: int) -> dict[str, float]:
    """The scene's EPDMS and sub-scores in ``stage`` (all 0 for a scene that did not score)."""
    found = [s for s in row.stages if int(s["stage"]) == stage] if row.outcome == "scored" else []
    if not found:
        return dict.fromkeys(COLUMNS, 0.0)
    return {"epdms": float(found[0]["epdms"]), **{k: float(found[0]["subscores"][k]) for k in COLUMNS[1:]}}


def stage_means(rows: list[SceneRow], stage: int) -> dict[str, float]:
    """Mean over the rows of each column in ``stage``."""
    values = [stage_values(row, stage) for row in rows]
    return {k: float(np.mean([v[k] for v in values])) if values else 0.0 for k in COLUMNS}


def by_type(rows: list[SceneRow], stage: int) -> dict[str, float]:
    """Mean EPDMS of ``stage`` per scene type, types sorted by name."""
    groups: dict[str, list[float]] = collections.defaultdict(list)
    for row in rows:
        groups[row.scenario_type].append(stage_values(row, stage)["epdms"])
    return {kind: float(np.mean(groups[kind])) for kind in sorted(groups)}


def load_rows(directory: str, mode: str | None) -> list[SceneRow]:
    """The rows of the one run in ``directory`` (the one in ``mode`` when it holds several)."""
    if not (Path(directory) / DB_NAME).is_file():  # opening a store would create an empty one there
        raise SystemExit(f"{directory}: no {DB_NAME} (not a run directory or leaderboard entry folder)")
    with ResultStore(Path(directory)) as store:
        chosen = [h for h, c in store.configs().items() if mode is None or c["mode"] == mode]
        if len(chosen) != 1:
            raise SystemExit(f"{directory}: expected one run, found {len(chosen)}; pass --mode")
        return store.rows(chosen[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--mode", choices=("pseudo", "closed-loop"), help="Pick the folder's run in this mode.")
    args = parser.parse_args()
    rows = load_rows(args.run, args.mode)
    stages = sorted({int(s["stage"]) for row in rows for s in row.stages}) or [1]
    print(f"{args.run}: {len(rows)} scenes, values x 100")
    print("stage | " + " | ".join(COLUMNS))
    for stage in stages:
        means = stage_means(rows, stage)
        print(f"{stage} | " + " | ".join(f"{100 * means[k]:.1f}" for k in COLUMNS))
    print(
        f"stage {stages[-1]} EPDMS by type: "
        + ", ".join(f"{k} {100 * v:.1f}" for k, v in by_type(rows, stages[-1]).items())
    )


if __name__ == "__main__":
    main()
