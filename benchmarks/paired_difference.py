"""The paired difference of two scored runs: mean per-scene EPDMS difference and its 95% interval.

Usage: python benchmarks/paired_difference.py RUN_A RUN_B

Each argument is a run directory written by ``metis-eval score`` (one run per directory). Scenes
are paired by id; a scene missing from either run, or not scored, counts 0 there, as in every
headline. The interval is the same seeded percentile bootstrap over scenes as the leaderboard's
(``metis_eval.runs.summary.paired_difference``), applied to the per-scene differences.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from metis_eval.runs.store import ResultStore
from metis_eval.runs.summary import paired_difference


def scene_scores(run_dir: Path) -> tuple[dict, dict[str, float]]:
    """(the run's config, scene id -> EPDMS) of the only run in ``run_dir``."""
    with ResultStore(run_dir) as store:
        configs = store.configs()
        if len(configs) != 1:
            raise SystemExit(f"{run_dir}: expected one run in results.sqlite, found {len(configs)}")
        ((config_hash, config),) = configs.items()
        return config, {row.scene_id: row.epdms if row.outcome == "scored" else 0.0 for row in store.rows(config_hash)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_a", type=Path)
    parser.add_argument("run_b", type=Path)
    args = parser.parse_args()
    (config_a, a), (config_b, b) = scene_scores(args.run_a), scene_scores(args.run_b)
    scenes = sorted(set(a) | set(b))
    result = {
        "a": {"agent": config_a["agent"], "epdms": float(np.mean([a.get(s, 0.0) for s in scenes]))},
        "b": {"agent": config_b["agent"], "epdms": float(np.mean([b.get(s, 0.0) for s in scenes]))},
        **paired_difference(a, b),
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
