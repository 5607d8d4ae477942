"""Each stage's own sub-scores in a two-stage run, overall and per scene type.

A closed-loop (or two-stage pseudo) run's headline multiplies stage 1 by stage 2 and its
headline sub-scores are stage 1's; this prints, for every stage, the mean over scenes of the
stage's EPDMS and of each of its sub-scores (values x 100), then the last stage's EPDMS per
scene type. A scene that did not score counts 0 in every column, as in every headline.

Usage:
    python benchmarks/stage_scores.py RUN [--mode closed-loop]   (RUN: a run folder, or DIR#HASH)
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

from metis_eval.runs.store import ResultStore, SceneRow, select_run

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


def load_rows(run: str, mode: str | None) -> list[SceneRow]:
    """The rows of the run ``run`` names (``DIR`` or ``DIR#HASH``; ``mode`` when it holds several)."""
    try:
        directory, config_hash, _ = select_run(run, mode)
    except (FileNotFoundError, LookupError) as err:
        raise SystemExit(str(err)) from None
    with ResultStore(directory) as store:
        return store.rows(config_hash)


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
