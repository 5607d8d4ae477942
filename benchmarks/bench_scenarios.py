"""Scenario generation speed and MCAP size per scene type.

Usage: python benchmarks/bench_scenarios.py [--per-type N]

Generates N scenes of every type (retries included, as a suite would), writes each as MCAP
and reads it back; prints a Markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from scenarios.generation.generate import SceneRejected, generate_scene
from scenarios.mcap_io import read_scenario, write_scenario
from scenarios.types import DRIVING_TYPES, ScenarioType


def bench_type(scene_type: ScenarioType, count: int, out: Path) -> dict:
    made, attempts, sizes, t_gen, t_write, t_read = 0, 0, [], 0.0, 0.0, 0.0
    seed = 800_000
    while made < count:
        attempts += 1
        start = time.perf_counter()
        try:
            scene = generate_scene(scene_type, seed, f"bench-{scene_type.value}-{made}").scenario
        except SceneRejected:
            t_gen += time.perf_counter() - start
            seed += 1
            continue
        t_gen += time.perf_counter() - start
        seed += 1
        start = time.perf_counter()
        path = write_scenario(scene, out / f"{scene.id}.mcap")
        t_write += time.perf_counter() - start
        start = time.perf_counter()
        read_scenario(path)
        t_read += time.perf_counter() - start
        sizes.append(path.stat().st_size)
        made += 1
    return {
        "type": scene_type.value,
        "scenes_per_s": count / t_gen,
        "attempts": attempts / count,
        "write_ms": 1e3 * t_write / count,
        "read_ms": 1e3 * t_read / count,
        "kib": np.mean(sizes) / 1024,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--per-type", type=int, default=4)
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}, one process")
    print("| type | scenes/s (generation incl. retries) | attempts/scene | write ms | read ms | MCAP KiB |")
    print("|---|---|---|---|---|---|")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene_type in DRIVING_TYPES:
            row = bench_type(scene_type, args.per_type, Path(tmp))
            rows.append(row)
            print(
                f"| {row['type']} | {row['scenes_per_s']:.2f} | {row['attempts']:.2f} | {row['write_ms']:.0f} | "
                f"{row['read_ms']:.0f} | {row['kib']:.0f} |",
                flush=True,
            )
    total_time = sum(args.per_type / r["scenes_per_s"] for r in rows)
    print(
        f"| **all types** | {len(rows) * args.per_type / total_time:.2f} | "
        f"{np.mean([r['attempts'] for r in rows]):.2f} | {np.mean([r['write_ms'] for r in rows]):.0f} | "
        f"{np.mean([r['read_ms'] for r in rows]):.0f} | {np.mean([r['kib'] for r in rows]):.0f} |"
    )


if __name__ == "__main__":
    main()
