"""CARLA towns: OpenDRIVE import time per town, and town scene generation per type.

Usage: python benchmarks/bench_towns.py [--per-type N] [--town Town03]

Needs the ``towns`` extra (py123d). Each town is parsed and converted in a fresh process (the
import is cached per process); scenes are generated as a suite would, retries included, and
written as MCAP. Prints Markdown tables for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from scenarios.generation.generate import SceneRejected, generate_scene
from scenarios.maps.features import towns_with
from scenarios.maps.opendrive import TOWNS
from scenarios.mcap_io import write_scenario
from scenarios.suites import TOWN_TYPES

_IMPORT = """
import json, time
start = time.perf_counter()
from scenarios.maps.opendrive import load_town
town = load_town({town!r})
print(json.dumps({{"wall": time.perf_counter() - start, "convert": town.import_seconds, "lanes": len(town.lanes),
    "junctions": len(set(town.junction_of.values())), "signalised": len(town.signalised),
    "stop_lines": len(town.stop_lines), "crosswalks": len(town.crosswalks), "walkways": len(town.walkways)}}))
"""


def bench_import(town: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _IMPORT.format(town=town)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_type(scene_type, town: str, count: int, out: Path) -> dict:
    made, attempts, sizes, seconds, seed = 0, 0, [], 0.0, 900_000
    while made < count and attempts < 60 * count:
        attempts += 1
        start = time.perf_counter()
        try:
            scene = generate_scene(scene_type, seed, f"bench-{scene_type.value}-{made}", town=town).scenario
        except SceneRejected:
            seconds += time.perf_counter() - start
            seed += 1
            continue
        seconds += time.perf_counter() - start
        seed += 1
        sizes.append(write_scenario(scene, out / f"{scene.id}.mcap").stat().st_size)
        made += 1
    return {
        "made": made,
        "attempts": attempts,
        "seconds": seconds,
        "kb": float(np.mean(sizes)) / 1024 if sizes else 0.0,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--per-type", type=int, default=3)
    parser.add_argument("--town", default="Town03")
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}")
    print(
        "\n| town | import (s, fresh process) | of which parse + convert (s) | lanes | junctions | signalised | "
        "stop lines | crosswalks | walkways |\n|---|---|---|---|---|---|---|---|---|"
    )
    for town in TOWNS:
        r = bench_import(town)
        print(
            f"| {town} | {r['wall']:.2f} | {r['convert']:.2f} | {r['lanes']} | {r['junctions']} | {r['signalised']} | "
            f"{r['stop_lines']} | {r['crosswalks']} | {r['walkways']} |"
        )
    print(f"\n| type ({args.town}) | scenes | attempts | s per kept scene | KiB per scene |\n|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for scene_type in TOWN_TYPES:
            if not towns_with(scene_type, (args.town,)):
                continue
            r = bench_type(scene_type, args.town, args.per_type, Path(tmp))
            per = r["seconds"] / max(r["made"], 1)
            print(f"| {scene_type.value} | {r['made']} | {r['attempts']} | {per:.1f} | {r['kb']:.0f} |")


if __name__ == "__main__":
    main()
