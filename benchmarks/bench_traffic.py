"""Reactive traffic speed: the array drivers against the highway-env drivers they reproduce.

Usage: python benchmarks/bench_traffic.py [--repeats N]

One process. For mini's busiest scenes (at least 20 logged vehicles) every logged vehicle is a
driver following the logged ego for a 4 s stage (40 ticks); a tick is one scene advanced by
0.1 s. Three ways, side by side on the same scenes: the highway-env reference drivers
(tests/scenarios/reference_reactive.py), the array drivers one scene at a time, and the array
drivers with every busy scene of the batch in one fleet (as closed-loop lockstep runs them).
NAVSIM's IDM (`navsim-idm`, shapely geometry, agents updated one after another as NAVSIM does) is
timed on the same scenes and egos for comparison; it is not array-based. Fleet creation (routes,
target speeds) is timed separately from ticking.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from scenarios.navsim_idm import NavsimIdmTraffic
from scenarios.reactive import ReactiveTraffic, tick_all
from scenarios.suites import load_suite
from scenarios.types import AgentType
from tests.scenarios import reference_reactive

TICKS = 40


def busy_scenes(min_vehicles: int = 20) -> list:
    suite = load_suite("mini")
    scenes = [suite.load(i) for i in suite.scene_ids]
    return [sc for sc in scenes if int((sc.tracks.agent_type == AgentType.VEHICLE).sum()) >= min_vehicles]


def egos(sc) -> np.ndarray:
    return sc.ego.states[sc.current_index : sc.current_index + TICKS + 1]


def time_reference(scenes) -> float:
    """Seconds per scene tick, highway-env drivers (construction excluded)."""
    total = 0.0
    for sc in scenes:
        traffic = reference_reactive.ReactiveTraffic(sc, sc.current_index)
        start = time.perf_counter()
        for state in egos(sc)[:TICKS]:
            traffic.tick(state)
        total += time.perf_counter() - start
    return total / (len(scenes) * TICKS)


def time_navsim_idm(scenes) -> float:
    """Seconds per scene tick, NAVSIM's IDM policy (construction excluded)."""
    total = 0.0
    for sc in scenes:
        path = egos(sc)
        traffic = NavsimIdmTraffic(sc, sc.current_index, path[0])
        start = time.perf_counter()
        for state in path[:TICKS]:
            traffic.tick(state)
        total += time.perf_counter() - start
    return total / (len(scenes) * TICKS)


def time_arrays(scenes, batched: bool) -> tuple[float, float]:
    """(seconds per scene tick, seconds per fleet creation per scene), array drivers."""
    groups = [scenes] if batched else [[sc] for sc in scenes]
    ticking = creating = 0.0
    for group in groups:
        traffics = [ReactiveTraffic(sc, sc.current_index) for sc in group]
        path = np.array([egos(sc) for sc in group])
        start = time.perf_counter()
        tick_all(traffics, path[:, 0])  # the first tick creates the fleet
        first = time.perf_counter()
        for k in range(1, TICKS):
            tick_all(traffics, path[:, k])
        end = time.perf_counter()
        fleet = traffics[0].fleet
        creating += first - start
        ticking += end - first
        assert fleet is not None
    n = len(scenes)
    return ticking / (n * (TICKS - 1)), creating / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    scenes = busy_scenes()
    vehicles = [int((sc.tracks.agent_type == AgentType.VEHICLE).sum()) for sc in scenes]
    time_arrays(scenes, batched=True)  # warm the map tables and numpy
    reference = min(time_reference(scenes) for _ in range(max(1, args.repeats // 2)))
    navsim = min(time_navsim_idm(scenes) for _ in range(max(1, args.repeats // 2)))
    single = min((time_arrays(scenes, batched=False) for _ in range(args.repeats)), key=lambda r: r[0])
    batched = min((time_arrays(scenes, batched=True) for _ in range(args.repeats)), key=lambda r: r[0])
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    print(f"machine: {machine}, python {platform.python_version()}, {time.strftime('%Y-%m-%d')}")
    names = ", ".join(sc.id for sc in scenes)
    print(f"scenes: {len(scenes)} ({names}); vehicles per scene {min(vehicles)}-{max(vehicles)}")
    print(f"{'drivers':48s} {'ms/tick':>8s} {'ticks/s':>8s} {'vs highway-env':>15s}")
    rows = [
        ("highway-env reference, one scene at a time", reference),
        ("array drivers, one scene at a time", single[0]),
        (f"array drivers, {len(scenes)} scenes in one fleet", batched[0]),
        ("NAVSIM's IDM (navsim-idm), one scene at a time", navsim),
    ]
    for name, seconds in rows:
        print(f"{name:48s} {seconds * 1e3:8.3f} {1 / seconds:8.0f} {reference / seconds:14.1f}x")
    print(f"fleet creation per scene: {single[1] * 1e3:.1f} ms alone, {batched[1] * 1e3:.1f} ms in a batch")


if __name__ == "__main__":
    main()
