"""Bounded memory: peak summed RSS and Pss of a ``metis-eval score`` run (driver plus workers).

Usage: python benchmarks/bench_memory.py [--suite navtest] [--agent constant_velocity] [--counts 50 500]
                                          [--workers 2]

Runs the real CLI in a subprocess (recordings on) and samples its whole process tree from
/proc/PID/smaps_rollup every 0.25 s. Two tree figures, because they answer different questions:
summed RSS counts a page shared by the driver and its workers (libraries, interpreter) once per
process, so it overstates the run; summed Pss splits each shared page between its processes, so
it is what the run holds. Flat memory means the peaks do not grow with the number of scenes:
rows and recordings stream to disk as scenes finish.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

# Run as a script, this directory is on sys.path; the measuring code lives beside it so a test
# can import it as ``benchmarks.memory``.
from memory import Peaks, report_header, report_row, watch


def score_command(args: argparse.Namespace, count: int, out: str) -> list[str]:
    """The ``metis-eval score`` command line for one run of ``count`` scenes."""
    command = [sys.executable, "-m", "metis_eval", "score", "--agent", args.agent, "--suite", args.suite]
    return command + ["--mode", args.mode, "--num-scenes", str(count), "--workers", str(args.workers), "--out", out]


def measure(command: list[str]) -> Peaks:
    """Run ``command`` and return the peaks of its process tree; exits if the run fails."""
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    peaks = watch(proc)
    if proc.returncode != 0:
        raise SystemExit(f"score failed with exit code {proc.returncode}")
    return peaks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="navtest")
    parser.add_argument("--agent", default="constant_velocity")
    parser.add_argument("--counts", type=int, nargs="+", default=[50, 500])
    parser.add_argument("--mode", default="closed-loop")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    print(f"# {args.agent} on {args.suite}, {args.mode}, {args.workers} workers, batch 8, recordings on")
    print("# RSS: shared pages counted in every process; Pss: shared pages split between them. MB = 2**20 B")
    print(report_header())
    for count in args.counts:
        with tempfile.TemporaryDirectory() as out:
            peaks = measure(score_command(args, count, out))
            size = sum(p.stat().st_size for p in Path(out, "recordings").glob("*.mcap")) / 1e6
        print(report_row(count, args.workers, peaks, size), flush=True)


if __name__ == "__main__":
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    main()
