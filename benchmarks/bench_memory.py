"""Bounded memory: peak RSS of a ``metis-eval score`` run (driver plus workers) for 50 and 500 scenes.

Usage: python benchmarks/bench_memory.py [--suite navtest] [--agent constant_velocity] [--counts 50 500]

Runs the real CLI in a subprocess (recordings on, 2 workers) and samples the resident memory of
its whole process tree from /proc every 0.25 s. Flat memory means the peak does not grow with
the number of scenes: rows and recordings stream to disk as scenes finish.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _children(pid: int) -> list[int]:
    try:
        tasks = Path(f"/proc/{pid}/task").iterdir()
        out = []
        for task in tasks:
            out += [int(c) for c in (task / "children").read_text().split()]
        return out
    except (FileNotFoundError, ProcessLookupError):
        return []


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError):
        pass
    return 0.0


def tree_rss(pid: int) -> tuple[float, float]:
    """(sum over the tree, the driver alone) in MB."""
    pids, stack = [], [pid]
    while stack:
        p = stack.pop()
        pids.append(p)
        stack += _children(p)
    return sum(_rss_mb(p) for p in pids), _rss_mb(pid)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="navtest")
    parser.add_argument("--agent", default="constant_velocity")
    parser.add_argument("--counts", type=int, nargs="+", default=[50, 500])
    parser.add_argument("--mode", default="closed-loop")
    args = parser.parse_args()
    print(f"# {args.agent} on {args.suite}, {args.mode}, 2 workers, batch 8, recordings on")
    print("| scenes | wall s | peak RSS, whole tree (MB) | peak RSS, driver (MB) | recordings MB |")
    print("|---|---|---|---|---|")
    for count in args.counts:
        with tempfile.TemporaryDirectory() as out:
            command = [sys.executable, "-m", "metis_eval", "score", "--agent", args.agent, "--suite", args.suite]
            command += ["--mode", args.mode, "--num-scenes", str(count), "--workers", "2", "--out", out]
            start = time.perf_counter()
            proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            peak_tree = peak_driver = 0.0
            while proc.poll() is None:
                total, driver = tree_rss(proc.pid)
                peak_tree, peak_driver = max(peak_tree, total), max(peak_driver, driver)
                time.sleep(0.25)
            wall = time.perf_counter() - start
            if proc.returncode != 0:
                raise SystemExit(f"score failed with exit code {proc.returncode}")
            size = sum(p.stat().st_size for p in Path(out, "recordings").glob("*.mcap")) / 1e6
        print(f"| {count} | {wall:.0f} | {peak_tree:.0f} | {peak_driver:.0f} | {size:.0f} |")


if __name__ == "__main__":
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    main()
