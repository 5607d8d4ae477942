"""The fast core's figures: pseudo-mode scoring with a warm and a cold reference cache, and a
closed-loop constant-velocity scene.

Usage: python benchmarks/bench_core.py [--repeats N] [--batch 8]

One process, one BLAS thread, the 24 mini scenes (12 two-stage frames each, 288 frames):

- pseudo two-stage scoring of constant-velocity plans, ``--batch`` scenes per
  ``score_pseudo_batch`` call as a worker's batch is scored: with the reference cache warm on
  disk (memory cleared before each pass, so entries are read and checked), warm in memory, and
  cold (an empty cache directory: every PDM-Closed reference, its log-replay scores and the human
  filter's columns built and written);
- a closed-loop scene of the constant-velocity agent (log traffic in stage 1, reactive in stage 2,
  ``--batch`` scenes in lockstep, warm cache), the rollout loop included.

Each figure is the best of ``--repeats`` passes.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import numpy as np

from agents import make_agent
from metis_eval.rollout import RolloutOptions, run_scenes
from metrics import cache
from metrics.scoring import score_pseudo_batch, two_stage_frames
from scenarios.suites import load_suite


def cv_plan(frame) -> np.ndarray:
    speed = frame.scenario.current_ego_state[3]
    return np.array([[0.5 * k * speed, 0.0, 0.0] for k in range(1, 9)])


def score_all(scenes, plans, batch: int) -> float:
    start = time.perf_counter()
    for i in range(0, len(scenes), batch):
        score_pseudo_batch(scenes[i : i + batch], plans[i : i + batch], "two-stage")
    return time.perf_counter() - start


def pseudo(scenes, batch: int, repeats: int) -> dict[str, float]:
    plans = [{f.key: cv_plan(f) for f in two_stage_frames(s)} for s in scenes]
    frames = sum(len(p) for p in plans)
    cold = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as root:
            os.environ["METIS_EVAL_CACHE"] = root
            cache.forget_memory()
            cold.append(score_all(scenes, plans, batch))
            disk = []
            for _ in range(repeats):
                cache.forget_memory()
                disk.append(score_all(scenes, plans, batch))
            memory = [score_all(scenes, plans, batch) for _ in range(repeats)]
    return {
        "frames": frames,
        "cold": min(cold) / frames,
        "disk": min(disk) / frames,
        "memory": min(memory) / frames,
    }


def closed_loop(scenes, batch: int, repeats: int) -> float:
    agent = make_agent("constant_velocity")
    options = RolloutOptions(mode="closed-loop", traffic="log", batch_size=batch)
    with tempfile.TemporaryDirectory() as root:
        os.environ["METIS_EVAL_CACHE"] = root
        cache.forget_memory()
        run_scenes(agent, scenes, options)  # builds the stage-1 references
        best = min(_timed(lambda: run_scenes(agent, scenes, options)) for _ in range(repeats))
    return best / len(scenes)


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch", type=int, default=8)
    args = parser.parse_args()
    suite = load_suite("mini")
    scenes = [suite.load(i) for i in suite.scene_ids]
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    print(f"machine: {machine}, python {platform.python_version()}, {time.strftime('%Y-%m-%d')}; one process")
    p = pseudo(scenes, args.batch, args.repeats)
    print(f"pseudo two-stage, {p['frames']} frames in batches of {args.batch} scenes:")
    for name, label in (("disk", "warm cache (disk)"), ("memory", "warm cache (memory)"), ("cold", "cold cache")):
        seconds = p[name]
        print(f"  {label:22s} {seconds * 1e3:7.2f} ms/frame {1 / seconds:7.0f} frames/s {seconds * 12e3:7.1f} ms/scene")
    cl = closed_loop(scenes, args.batch, args.repeats)
    print(f"closed-loop constant-velocity scene (log, then reactive), batch {args.batch}: {cl * 1e3:.1f} ms/scene")


if __name__ == "__main__":
    main()
