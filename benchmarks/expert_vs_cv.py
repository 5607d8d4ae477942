"""The logged expert's plan and constant velocity on mini in pseudo mode: the design notes' table.

Usage: python benchmarks/expert_vs_cv.py [--suite mini] [--traffic log navsim-idm]

For each traffic mode: stage-1, stage-2 and two-stage EPDMS (NAVSIM's two-stage protocol), the
one-stage EPDMS (the t0 frame with its EC pair) and PDMS of the t0 frame, means over scenes.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

from metrics.scoring import ScoringOptions, score_one_stage, score_two_stage, two_stage_frames
from metrics.traffic import TRAFFIC_MODES, traffic_policy
from scenarios.geometry import to_local
from scenarios.suites import load_suite


def expert_plan(parent, frame):
    start = frame.scenario.current_index
    return to_local(parent.ego.states[start + 5 * np.arange(1, 9), :3], frame.scenario.current_ego_state[:3])


def constant_velocity_plan(parent, frame):
    v = frame.scenario.current_ego_state[3]
    return np.array([[0.5 * k * v, 0.0, 0.0] for k in range(1, 9)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="mini")
    parser.add_argument("--traffic", nargs="+", default=["log", "navsim-idm"], choices=TRAFFIC_MODES)
    args = parser.parse_args()
    suite = load_suite(args.suite)
    scenes = [suite.load(i) for i in suite.scene_ids]
    print(
        "| plan | traffic | stage-1 EPDMS | stage-2 EPDMS | two-stage EPDMS | one-stage EPDMS | PDMS (t0) | s/scene |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for traffic in args.traffic:
        options = ScoringOptions(traffic=traffic_policy(traffic))
        for name, plan in (("the expert's logged future", expert_plan), ("constant velocity", constant_velocity_plan)):
            rows, start = [], time.perf_counter()
            for scene in scenes:
                plans = {f.key: plan(scene, f) for f in two_stage_frames(scene)}
                two = score_two_stage(scene, plans, options)
                one = score_one_stage(scene, plans, options)
                rows.append((two.epdms.stage_one, two.epdms.stage_two, two.epdms.combined, one.epdms, two.pdms))
            wall = (time.perf_counter() - start) / len(scenes)
            means = np.mean(rows, axis=0)
            print(f"| {name} | {traffic} | " + " | ".join(f"{v:.3f}" for v in means) + f" | {wall:.2f} |", flush=True)


if __name__ == "__main__":
    main()
