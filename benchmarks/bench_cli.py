"""The CLI's start-up, and its per-scene cost beside the core's, in one run.

Usage: python benchmarks/bench_cli.py [--repeats 5] [--scene-repeats 3] [--cache DIR] [--no-scenes]
       [--recordings]

Start-up: the wall time of ``metis-eval --help``, ``metis-eval scenarios list`` and
``metis-eval agents list`` (the console script next to this interpreter), best of ``--repeats``,
output to /dev/null.

Per scene: constant velocity on the 24 mini scenes, the reference cache warm on disk
(``--cache``, default the user's; built first where it is not), no recordings, one worker.

- CLI: ``metis-eval score ... --num-scenes 24`` less ``--num-scenes 1``, over the 23 scenes
  between them, each run in a fresh run directory. The subtraction removes what a run pays once
  (imports, worker start, the agent, the pool's end); what remains is what a scene costs:
  reading and decoding it, driving and scoring it, its row (the pipe, the store), and its share
  of the report at the end.
- core: in this process, with the scenes loaded first, as ``benchmarks/bench_core.py`` measures
  it: pseudo-mode ``score_pseudo_batch`` of constant-velocity plans, 8 scenes a call, the
  memory cache cleared before each pass (entries read from disk); closed loop ``run_scenes``,
  batch 8, the cache warm in memory (bench_core's figure) and read from disk (as a worker reads
  it). ``run_scenes`` in pseudo mode (observations and the agent's plans too) is shown beside it.
  Those passes reuse one set of scene objects, whose per-scene caches (map layers, the road
  graph) are then warm from the first pass on; a run meets each scene once, newly decoded. The
  "fresh" passes (the ratio's reference) decode the scenes again before each pass, untimed, so
  that work is counted as a run counts it and only decoding is left out.
- ``--recordings``: the CLI runs once more as ``metis-eval score`` runs by default, writing an
  MCAP recording per scene and, at the end, its report page (work the core does not do).

The per-scene figures are measured in ``--scene-repeats`` rounds, each running every core pass
and every CLI run once, so a change in the machine's load falls on the core and the CLI alike;
each figure is its best round. The core's figures are wall time and CPU time (of this process;
on a loaded machine read the CPU times, which its load stretches less); the CLI's are wall time
only: its workers fork from a fork server (:mod:`metis_eval.runs.pool`) whose CPU time never
comes back to this process, so run it on an idle machine. The ratio is the CLI's wall time
over the fresh core's.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # as a worker pins itself (--threads 1)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

BENCHMARKS = Path(__file__).resolve().parent
STARTUP = (("--help",), ("scenarios", "list"), ("agents", "list"))
SCORE = ("score", "--agent", "constant_velocity", "--suite", "mini", "--workers", "1")
MODES = ("closed-loop", "pseudo")
SCENES = 24  # mini's


def metis_eval() -> list[str]:
    """The ``metis-eval`` console script of this interpreter's environment (else ``python -m metis_eval``)."""
    script = Path(sys.executable).with_name("metis-eval")
    return [str(script)] if script.exists() else [sys.executable, "-m", "metis_eval"]


def best_wall(command: Sequence[str], repeats: int, env: dict[str, str] | None = None) -> float:
    """The shortest wall time of ``repeats`` runs of ``command`` (output discarded; a failure stops the benchmark)."""
    return min(timed_run(command, env)[0] for _ in range(repeats))


def timed_run(command: Sequence[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """(wall seconds, CPU seconds of the command and every process it waited for) of one run.

    The CPU time misses the workers of a run (forked by a fork server: see the module's
    docstring); it is kept for commands without them.
    """
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, env=env)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def startup(repeats: int) -> list[tuple[str, float]]:
    """(command, best wall seconds) for the three commands that should answer at once."""
    base = metis_eval()
    best_wall([*base, "--help"], 1)  # a first run fills the OS page cache; it is not counted
    return [(f"metis-eval {' '.join(args)}", best_wall([*base, *args], repeats)) for args in STARTUP]


def warm_cache(cache: Path) -> None:
    """Build the mini suite's references where they are missing (a no-op on a warm cache)."""
    env = os.environ | {"METIS_EVAL_CACHE": str(cache)}
    subprocess.run([*metis_eval(), "scenarios", "cache", "--suite", "mini"], check=True, env=env)


def cli_run(mode: str, num: int, cache: Path, record: bool) -> tuple[float, float]:
    """(wall, CPU) seconds of one ``metis-eval score`` run of the first ``num`` mini scenes, in a fresh directory."""
    env = os.environ | {"METIS_EVAL_CACHE": str(cache)}
    recording = "--record" if record else "--no-record"
    with tempfile.TemporaryDirectory() as out:
        command = [*metis_eval(), *SCORE, recording, "--mode", mode, "--num-scenes", str(num), "--out", out]
        return timed_run(command, env)


@contextlib.contextmanager
def cache_at(cache: Path) -> Iterator[None]:
    """Point this process's reference cache at ``cache`` (and forget what it holds in memory)."""
    from metrics import cache as references

    before = os.environ.get("METIS_EVAL_CACHE")
    os.environ["METIS_EVAL_CACHE"] = str(cache)
    references.forget_memory()
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("METIS_EVAL_CACHE")
        else:
            os.environ["METIS_EVAL_CACHE"] = before
        references.forget_memory()


def timed(fn: Callable[[], object], before: Callable[[], object] = lambda: None) -> tuple[float, float]:
    """(wall, CPU) seconds of one call of ``fn`` in this process, ``before`` run (untimed) first."""
    before()
    start, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - start, time.process_time() - cpu


class Core:
    """The core's passes over the 24 mini scenes, loaded once (see the module docstring).

    Args:
        cache: The warm reference cache.
        batch: Scenes per ``score_pseudo_batch`` call and per lockstep batch.
    """

    def __init__(self, cache: Path, batch: int = 8) -> None:
        sys.path.insert(0, str(BENCHMARKS))
        from bench_core import cv_plan

        from agents import make_agent
        from metis_eval.rollout import RolloutOptions, run_scenes
        from metrics.scoring import two_stage_frames
        from scenarios.suites import load_suite

        self.suite = load_suite("mini")
        self.cache, self.batch, self.run_scenes = cache, batch, run_scenes
        self.scenes = self.decoded()
        self.agent = make_agent("constant_velocity")
        self.plans = [{f.key: cv_plan(f) for f in two_stage_frames(s)} for s in self.scenes]
        self.closed = RolloutOptions(mode="closed-loop", traffic="log", batch_size=batch)
        self.pseudo = RolloutOptions(mode="pseudo", traffic="log", batch_size=batch)

    def decoded(self) -> list:
        """The scenes decoded afresh: new objects, none of whose per-scene caches (map layers, road graph) is warm."""
        return [self.suite.load(scene_id) for scene_id in self.suite.scene_ids]

    def one_pass(self) -> dict[str, tuple[float, float]]:
        """Each figure once: name -> (wall, CPU) seconds for all the scenes."""
        from bench_core import score_all

        from metrics import cache as references

        forget, run, scenes, agent = references.forget_memory, self.run_scenes, self.scenes, self.agent
        with cache_at(self.cache):
            run(agent, scenes, self.closed)  # the code's own first-use costs, and the memory cache filled
            figures = {"closed loop, memory": timed(lambda: run(agent, scenes, self.closed))}
            figures["closed loop, disk"] = timed(lambda: run(agent, scenes, self.closed), forget)
            figures["pseudo scorer, disk"] = timed(lambda: score_all(scenes, self.plans, self.batch), forget)
            figures["pseudo rollout, disk"] = timed(lambda: run(agent, scenes, self.pseudo), forget)
            # As a run meets its scenes: decoded (before the clock), but each object new, so its
            # map preprocessing is paid once per scene as in a run, not once per benchmark.
            fresh: list = []

            def decode() -> None:
                forget()
                fresh[:] = self.decoded()

            figures["closed loop, fresh"] = timed(lambda: run(agent, fresh, self.closed), decode)
            figures["pseudo scorer, fresh"] = timed(lambda: score_all(fresh, self.plans, self.batch), decode)
        return figures


def measure(cache: Path, repeats: int, record: bool) -> dict[tuple[str, ...], tuple[float, float]]:
    """Every per-scene figure, (wall, CPU) seconds, the best of ``repeats`` rounds.

    A round runs every core pass and every CLI run once, so a change in the machine's load falls
    on the core and the CLI alike. Keys: ``("core", name)`` and ``("cli", mode, recorded)``.
    """
    core = Core(cache)
    samples: dict[tuple, list[tuple[float, float]]] = collections.defaultdict(list)
    kinds = (False, True) if record else (False,)
    for _ in range(repeats):
        for name, figure in core.one_pass().items():
            samples[("core", name)].append(figure)
        for mode in MODES:
            for recorded in kinds:
                for num in (1, SCENES):
                    samples[("cli", mode, str(recorded), str(num))].append(cli_run(mode, num, cache, recorded))
    best = {key: (min(w for w, _ in runs), min(c for _, c in runs)) for key, runs in samples.items()}
    out = {key: (w / SCENES, c / SCENES) for key, (w, c) in best.items() if key[0] == "core"}
    for mode in MODES:
        for recorded in kinds:
            (w24, c24), (w1, c1) = (best[("cli", mode, str(recorded), str(n))] for n in (SCENES, 1))
            out[("cli", mode, str(recorded))] = ((w24 - w1) / (SCENES - 1), (c24 - c1) / (SCENES - 1))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="Runs of each start-up command (best counts).")
    parser.add_argument("--scene-repeats", type=int, default=3, help="Runs of each score run and core pass.")
    parser.add_argument("--cache", type=Path, default=None, help="Reference cache (default: the user's).")
    parser.add_argument("--no-scenes", action="store_true", help="Start-up only.")
    parser.add_argument("--recordings", action="store_true", help="Also the CLI with recordings (its default).")
    args = parser.parse_args()
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"# {machine}, python {platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M')}, load {load}")
    print("| command | best wall s |")
    print("|---|---|")
    for command, seconds in startup(args.repeats):
        print(f"| `{command}` | {seconds:.3f} |")
    if args.no_scenes:
        return
    from metrics.cache import cache_root

    cache = args.cache or cache_root()
    warm_cache(cache)
    figures = measure(cache, args.scene_repeats, args.recordings)
    print(f"\n# per scene, constant velocity on mini, warm cache {cache}, batch 8, one worker")
    print("# core cells: wall ms / CPU ms; CLI cells: wall ms (its workers' CPU time is not seen here)")
    print("# core, fresh scenes: each pass on newly decoded scene objects (a run's case); the ratio is to it")
    print(
        "| mode | core, fresh scenes | core (bench_core) | core, other ways | CLI, no recordings | CLI / core (wall) |"
    )
    print("|---|---|---|---|---|---|")
    rows = (
        (
            "closed-loop",
            "closed loop, fresh",
            "closed loop, memory",
            "closed loop, cache read from disk",
            "closed loop, disk",
        ),
        ("pseudo", "pseudo scorer, fresh", "pseudo scorer, disk", "run_scenes (plans too)", "pseudo rollout, disk"),
    )
    for mode, reference, warm, label, other in rows:
        core, cli = figures[("core", reference)], figures[("cli", mode, "False")]
        warm_figure, other_figure = _ms(figures[("core", warm)]), _ms(figures[("core", other)])
        print(
            f"| {mode} | {_ms(core)} | {warm_figure} | {label}: {other_figure} | {_wall(cli)} | {_ratio(cli, core)} |"
        )
    for mode, reference, *_ in rows:
        if ("cli", mode, "True") in figures:
            core, cli = figures[("core", reference)], figures[("cli", mode, "True")]
            print(
                f"| {mode}, CLI with recordings and report pages (its default) | {_ms(core)} | - | {_wall(cli)} "
                f"| {_ratio(cli, core)} |"
            )


def _ms(figure: tuple[float, float]) -> str:
    return f"{figure[0] * 1e3:.1f} / {figure[1] * 1e3:.1f}"


def _wall(figure: tuple[float, float]) -> str:
    return f"{figure[0] * 1e3:.1f}"


def _ratio(cli: tuple[float, float], core: tuple[float, float]) -> str:
    return f"{cli[0] / core[0]:.2f}x"


if __name__ == "__main__":
    main()
