"""Batched inference: scenes/s of a scoring run for Metis tiny in closed loop, by batch size and workers.

Usage: python benchmarks/bench_runs.py [--num 24] [--agent metis] [--batches 1 8 24] [--workers 1 2]

Each configuration scores the same first ``--num`` mini scenes (mini has 24) into a fresh run
directory, without recordings, in worker processes pinned to one BLAS/torch thread. Wall times include worker
start-up (importing torch, loading the checkpoint), as a user of ``metis-eval score`` sees them. That start-up
is also measured alone (a spawned worker built and ready, the median of three) and the last column rates the
scenes on the time after it, what a run of many more scenes than mini's 24 converges to.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import tempfile
import time

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

from metis_eval.runs import Execution, ScoreConfig, run
from metis_eval.runs.config import parse_option
from metis_eval.runs.execute import RunIdentity, start_worker


def _ready(conn, config: ScoreConfig) -> None:
    start_worker(RunIdentity(config, "", ""), 1)
    conn.send("ready")


def startup_seconds(config: ScoreConfig) -> float:
    """Seconds from spawning a worker to its agent and suite being ready (median of three)."""
    ctx = multiprocessing.get_context("spawn")
    times = []
    for _ in range(3):
        parent, child = ctx.Pipe()
        start = time.perf_counter()
        process = ctx.Process(target=_ready, args=(child, config))
        process.start()
        parent.recv()
        times.append(time.perf_counter() - start)
        process.join()
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num", type=int, default=24)
    parser.add_argument("--agent", default="metis")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8, 24])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--mode", default="closed-loop")
    parser.add_argument("-o", "--agent-option", action="append", default=[], help="KEY=VALUE")
    args = parser.parse_args()
    options = tuple(sorted(parse_option(o) for o in args.agent_option))
    config = ScoreConfig(
        agent=args.agent, suite="mini", mode=args.mode, num_scenes=args.num, record=False, agent_options=options
    )
    startup = startup_seconds(config)
    print(f"# {args.agent} {dict(options)} on the first {args.num} mini scenes, {args.mode}, no recordings")
    print(f"# {time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores; worker start-up alone: {startup:.1f} s")
    print("| workers | batch | wall s | scenes/s | vs batch 1, same workers | scenes/s after start-up | vs batch 1 |")
    print("|---|---|---|---|---|---|---|")
    for workers in args.workers:
        base = steady_base = None
        for batch in args.batches:
            with tempfile.TemporaryDirectory() as tmp:
                start = time.perf_counter()
                result = run(config, Execution(workers=workers, batch_size=batch), tmp)
                wall = time.perf_counter() - start
            if result.summary["coverage"] < 1.0:
                raise SystemExit(f"not every scene scored: {result.summary['failed']}")
            rate, steady = args.num / wall, args.num / (wall - startup)
            base, steady_base = base or rate, steady_base or steady
            print(
                f"| {workers} | {batch} | {wall:.1f} | {rate:.2f} | {rate / base:.2f}x "
                f"| {steady:.2f} | {steady / steady_base:.2f}x |"
            )


if __name__ == "__main__":
    main()
