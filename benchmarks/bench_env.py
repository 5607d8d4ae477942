"""Environment speed: ticks per second without rendering, and sensor frames per second.

Usage: python benchmarks/bench_env.py

Closed-loop stages on the mini scenes with the most agents, constant-velocity plans, no reward
or events (pure stepping: tracker + traffic), log replay and reactive traffic; then camera
(128x128) and BEV (128x128, 5 channels) renders of the stage's states.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")

from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from scenarios.suites import load_suite


def ticks_per_second(scenes, traffic: str, events: bool = False) -> tuple[float, float]:
    config = EnvConfig(traffic=traffic, camera=None, reward="none", events=events)
    ticks, seconds, agents = 0, 0.0, []
    for scene in scenes:
        state = core.reset(scene, config)
        agents.append(int(scene.tracks.valid[:, scene.current_index].sum()))
        start = time.perf_counter()
        while not state.done:
            v = state.ego_state[3]
            state, _ = core.step(state, np.array([[0.5 * k * v, 0.0, 0.0] for k in range(1, 9)]))
        seconds += time.perf_counter() - start
        ticks += state.step - state.start
    return ticks / seconds, float(np.mean(agents))


def frames_per_second(scenes, which: str) -> float:
    config = EnvConfig(camera=EnvConfig().camera if which == "camera" else None, bev=None, reward="none", events=False)
    if which == "bev":
        from metis_eval.sensors.bev import BevConfig

        config = EnvConfig(camera=None, bev=BevConfig(), reward="none", events=False)
    frames, seconds = 0, 0.0
    for scene in scenes:
        sensors = core.Sensors(scene, config)
        state = core.reset(scene, config)
        core.observe(state, sensors)  # builds the map texture once per scene
        start = time.perf_counter()
        for _ in range(40):
            core.observe(state, sensors)
        seconds += time.perf_counter() - start
        frames += 40
    return frames / seconds


def main() -> None:
    suite = load_suite("mini")
    scenes = sorted((suite.load(i) for i in suite.scene_ids), key=lambda s: -s.tracks.num_agents)[:8]
    print(f"machine: {platform.machine()}, Python {platform.python_version()}, one process, OMP_NUM_THREADS=1")
    print("| measurement | value |\n|---|---|")
    for traffic in ("log", "reactive"):
        rate, agents = ticks_per_second(scenes, traffic)
        print(f"| env ticks/s, {traffic} traffic, no rendering (mean {agents:.0f} agents) | {rate:.0f} |")
    rate, _ = ticks_per_second(scenes, "log", events=True)
    print(f"| env ticks/s, log traffic, with per-step event detection | {rate:.0f} |")
    print(f"| camera frames/s (128x128, observe() incl. boxes) | {frames_per_second(scenes, 'camera'):.0f} |")
    print(f"| BEV frames/s (128x128x5) | {frames_per_second(scenes, 'bev'):.0f} |")


if __name__ == "__main__":
    main()
