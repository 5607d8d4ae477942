"""Proposals scored per second, tracker included, on the mini scenes.

Usage: python benchmarks/bench_metrics.py [--repeats N]

For each mini scene: simulate P noisy copies of the expert plan with the LQR + bicycle and
score them with every v1 and v2 metric (one `score_proposals` call), P = 1 and 64. Also times
a full `score_frame` (agent + PDM-Closed reference + human filter) per scene.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

from metrics.scorer import score_proposals
from metrics.scoring import score_frame
from metrics.world import scoring_world
from scenarios.kinematics import simulate_plans
from scenarios.suites import load_suite


def time_batch(scene, world, count: int, repeats: int, rng) -> tuple[float, float]:
    plans = scene.human_future_poses[None] + rng.normal(0.0, 0.5, (count, 8, 3)) * np.array([1.0, 1.0, 0.05])
    simulate_plans(plans, scene.current_ego_state)
    t_track = t_total = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        states = simulate_plans(plans, scene.current_ego_state)
        middle = time.perf_counter()
        score_proposals(states, world)
        end = time.perf_counter()
        t_track += middle - start
        t_total += end - start
    return t_track / repeats, t_total / repeats


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    suite = load_suite("mini")
    scenes = [suite.load(i) for i in suite.scene_ids]
    rng = np.random.default_rng(0)
    print(f"machine: {platform.machine()}, Python {platform.python_version()}, one process, OMP_NUM_THREADS=1")
    print(f"{len(scenes)} mini scenes, {args.repeats} repeats")
    print("| proposals per call | tracking ms/call | tracking + scoring ms/call | proposals/s (tracking + scoring) |")
    print("|---|---|---|---|")
    for count in (1, 64):
        tracks, totals = [], []
        for scene in scenes:
            world = scoring_world(scene)
            score_proposals(
                simulate_plans(scene.human_future_poses[None], scene.current_ego_state), world
            )  # warm caches
            track, total = time_batch(scene, world, count, args.repeats, rng)
            tracks.append(track)
            totals.append(total)
        print(
            f"| {count} | {1e3 * np.mean(tracks):.1f} | {1e3 * np.mean(totals):.1f} | {count / np.mean(totals):.0f} |"
        )
    start = time.perf_counter()
    for scene in scenes:
        score_frame(scene, scene.human_future_poses)
    per_scene = (time.perf_counter() - start) / len(scenes)
    print(
        f"\nscore_frame (agent + PDM-Closed reference + human filter): {1e3 * per_scene:.0f} ms per frame, "
        f"{1 / per_scene:.1f} frames/s"
    )


if __name__ == "__main__":
    main()
