"""The paired difference of two scored runs: mean per-scene EPDMS difference and its 95% interval.

Usage: python benchmarks/paired_difference.py RUN_A RUN_B [--mode closed-loop] [--common] [--exclude RUN]

Each argument is a run directory written by ``metis-eval score`` or a leaderboard entry's folder.
A folder that holds several runs (a leaderboard entry scored in both modes) needs ``--mode`` or a
run named by its config hash (or a prefix of it) after a ``#``: ``runs/x/entry#1dce0a``. Scenes
are paired by id; a scene missing from either run, or not scored, counts 0 there, as in every
headline (``--common`` instead pairs only the scenes both runs hold; ``--exclude RUN`` leaves out
the scenes a third run holds, e.g. the ones a sweep chose its setting on). The interval is the same
seeded percentile bootstrap over scenes as the leaderboard's
(``metis_eval.runs.summary.paired_difference``), applied to the per-scene differences; each
run's own mean comes with its interval too (``bootstrap_ci`` over its per-scene scores).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from metis_eval.runs.store import ResultStore, select_run
from metis_eval.runs.summary import bootstrap_ci, paired_difference


def scene_scores(run: str, mode: str | None = None) -> tuple[dict, dict[str, float]]:
    """(the run's config, scene id -> EPDMS) of the run ``run`` names (``DIR`` or ``DIR#HASH``)."""
    try:
        directory, config_hash, config = select_run(run, mode)
    except (FileNotFoundError, LookupError) as err:
        raise SystemExit(str(err)) from None
    with ResultStore(directory) as store:
        return config, store.epdms_by_scene(config_hash)


def common_scenes(a: dict[str, float], b: dict[str, float]) -> tuple[dict[str, float], dict[str, float]]:
    """Both runs' scores restricted to the scenes both of them hold."""
    shared = set(a) & set(b)
    return {k: v for k, v in a.items() if k in shared}, {k: v for k, v in b.items() if k in shared}


def without_scenes(scores: dict[str, float], excluded: set[str]) -> dict[str, float]:
    """The scores of every scene not in ``excluded``."""
    return {k: v for k, v in scores.items() if k not in excluded}


def run_headline(config: dict, scores: list[float]) -> dict:
    """One run's agent, mean EPDMS over the paired scenes and its own 95% interval (as the leaderboard's)."""
    low, high = bootstrap_ci(scores)
    return {"agent": config["agent"], "epdms": float(np.mean(scores)), "ci95": [low, high]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_a")
    parser.add_argument("run_b")
    parser.add_argument("--mode", choices=("pseudo", "closed-loop"), help="Pick each folder's run in this mode.")
    parser.add_argument(
        "--common", action="store_true", help="Pair only the scenes both runs hold (a 200-scene run against a 500)."
    )
    parser.add_argument(
        "--exclude",
        metavar="RUN",
        help="Leave out the scenes this run holds (the scenes a sweep chose its setting on: held-out pairing).",
    )
    args = parser.parse_args()
    (config_a, a), (config_b, b) = scene_scores(args.run_a, args.mode), scene_scores(args.run_b, args.mode)
    if args.common:
        a, b = common_scenes(a, b)
    if args.exclude:
        held_in = set(scene_scores(args.exclude, args.mode)[1])
        a, b = without_scenes(a, held_in), without_scenes(b, held_in)
    scenes = sorted(set(a) | set(b))
    result = {
        "a": run_headline(config_a, [a.get(s, 0.0) for s in scenes]),
        "b": run_headline(config_b, [b.get(s, 0.0) for s in scenes]),
        **paired_difference(a, b),
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
