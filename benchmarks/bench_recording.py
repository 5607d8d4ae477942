"""Recording budget: MCAP bytes per scene and the recorder's cost per plan, on ``mini``.

Usage: python benchmarks/bench_recording.py [--num 24] [--agent constant_velocity]

Runs each mode twice over the same scenes, without and with the recorder (default camera
settings: a 128 px JPEG at every plan), interleaved scene by scene so both see the same machine
load, and prints a markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

from agents import make_agent
from metis_eval.recording import McapRecorder
from metis_eval.rollout import RolloutOptions, rollout
from scenarios.suites import load_suite


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num", type=int, default=24)
    parser.add_argument("--agent", default="constant_velocity")
    args = parser.parse_args()
    suite = load_suite("mini")
    scenes = [suite.load(sid) for sid in suite.scene_ids[: args.num]]
    agent = make_agent(args.agent)
    print(f"# {len(scenes)} mini scenes, agent {args.agent}, log traffic")
    print("| mode | plans/scene | MB/scene (mean) | MB/scene (max) | s/scene without | s/scene with | ms per plan |")
    print("|---|---|---|---|---|---|---|")
    for mode in ("closed-loop", "pseudo"):
        options = RolloutOptions(mode=mode)
        plain, recorded, sizes, plans = [], [], [], []
        with tempfile.TemporaryDirectory() as tmp:
            for scene in scenes:
                start = time.perf_counter()
                rollout(agent, scene, options)
                plain.append(time.perf_counter() - start)
                recorder = McapRecorder(tmp)
                start = time.perf_counter()
                rollout(agent, scene, options, [recorder])
                recorded.append(time.perf_counter() - start)
                sizes.append(recorder.paths[0].stat().st_size / 1e6)
                plans.append(16 if mode == "closed-loop" else 2 + 2 * len(scene.variants))
        overhead_ms = 1e3 * (np.sum(recorded) - np.sum(plain)) / np.sum(plans)
        print(
            f"| {mode} | {np.mean(plans):.0f} | {np.mean(sizes):.2f} | {np.max(sizes):.2f} | "
            f"{np.mean(plain):.2f} | {np.mean(recorded):.2f} | {overhead_ms:.1f} |"
        )


if __name__ == "__main__":
    main()
