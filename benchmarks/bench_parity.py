"""What the NAVSIM-faithful scorer costs per frame on mini: PDM-Closed, a scored frame, NAVSIM's IDM.

Usage: python benchmarks/bench_parity.py

Over the 144 two-stage frames of the 24 mini scenes (one process): PDM-Closed's plan alone (its
route correction, centreline, 15 unrolled proposals, their tracking and its own score), a full
``score_frame`` of the logged plan with log-replay and with NAVSIM's reactive traffic (agent,
reference, and the human filter's pass on original frames), and one NAVSIM-IDM rollout.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import numpy as np

from metrics.scoring import ScoringOptions, reference_plan, score_frame, two_stage_frames
from metrics.traffic import navsim_idm_policy
from scenarios.geometry import to_local
from scenarios.navsim_idm import navsim_idm_rollout
from scenarios.suites import load_suite


def timed(fn, items) -> float:
    start = time.perf_counter()
    for item in items:
        fn(item)
    return (time.perf_counter() - start) / len(items) * 1e3


def main() -> None:
    suite = load_suite("mini")
    frames = []
    for scene in (suite.load(i) for i in suite.scene_ids):
        for spec in two_stage_frames(scene):
            if not spec.key.endswith("prev"):
                sc = spec.scenario
                plan = to_local(scene.ego.states[sc.current_index + 5 * np.arange(1, 9), :3], sc.current_ego_state[:3])
                frames.append((sc, plan))
    options = ScoringOptions()
    reactive = ScoringOptions(traffic=navsim_idm_policy)

    def pdm(item):
        sc, _ = item
        start = sc.current_index
        reference_plan(sc, start, sc.ego.states[start], sc.tracks.window(start, 1), options)

    def rollout(item):
        sc, _ = item
        start = sc.current_index
        navsim_idm_rollout(sc, start, np.repeat(sc.ego.states[start][None], 41, axis=0))

    rows = [
        ("PDM-Closed plan (reference)", timed(pdm, frames)),
        ("score_frame, log replay", timed(lambda f: score_frame(f[0], f[1], options=options), frames)),
        ("score_frame, navsim-idm traffic", timed(lambda f: score_frame(f[0], f[1], options=reactive), frames)),
        ("one NAVSIM-IDM rollout (41 frames)", timed(rollout, frames)),
    ]
    print(f"{len(frames)} frames (mini, stage 1 and stage 2)")
    print("| measurement | ms per frame |\n|---|---|")
    for name, ms in rows:
        print(f"| {name} | {ms:.1f} |")


if __name__ == "__main__":
    main()
