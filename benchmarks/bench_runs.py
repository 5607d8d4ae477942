"""Batched inference: scenes/s of a scoring run for Metis tiny in closed loop, by batch size and workers.

Usage: python benchmarks/bench_runs.py [--num 24] [--agent metis] [--batches 1 8 24] [--workers 1 2]

Each configuration scores the same first ``--num`` mini scenes (mini has 24) into a fresh run
directory, without recordings, in worker processes pinned to one BLAS/torch thread. Times include worker
start-up (importing torch, loading the checkpoint), as a user of ``metis-eval score`` sees them.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

from metis_eval.runs import Execution, ScoreConfig, run
from metis_eval.runs.config import parse_option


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
    print(f"# {args.agent} {dict(options)} on the first {args.num} mini scenes, {args.mode}, no recordings")
    print("| workers | batch | wall s | scenes/s | vs batch 1, same workers |")
    print("|---|---|---|---|---|")
    for workers in args.workers:
        base = None
        for batch in args.batches:
            with tempfile.TemporaryDirectory() as tmp:
                start = time.perf_counter()
                result = run(config, Execution(workers=workers, batch_size=batch), tmp)
                wall = time.perf_counter() - start
            if result.summary["coverage"] < 1.0:
                raise SystemExit(f"not every scene scored: {result.summary['failed']}")
            rate = args.num / wall
            base = base or rate
            print(f"| {workers} | {batch} | {wall:.1f} | {rate:.2f} | {rate / base:.2f}x |")


if __name__ == "__main__":
    main()
