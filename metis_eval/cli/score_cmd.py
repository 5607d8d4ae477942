"""``metis-eval score`` and ``metis-eval verify``.

The harness (``metis_eval.runs``, the rollout, metrics, highway-env, torch) is imported inside
the commands, never here: ``metis-eval --help`` imports this module and must stay fast.
"""

from __future__ import annotations

import contextlib
import re
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table
from rich.text import Text

from metis_eval.cli.errors import (
    FormatOption,
    build_error,
    check_out_dir,
    console,
    fail,
    harness_failure,
    message_of,
    print_json,
)
from metis_eval.text import printable

if TYPE_CHECKING:
    from metis_eval.runs.config import Execution, ScoreConfig


def _stdout() -> Console:
    return Console(width=None if sys.stdout.isatty() else 160)


AgentOptions = Annotated[
    list[str] | None,
    typer.Option(
        "--agent-option",
        "-o",
        help="Agent option KEY=VALUE (repeatable; -o a=1,b=2 is two). `metis-eval agents show NAME` lists them.",
    ),
]
TrafficOption = Annotated[
    str | None,
    typer.Option(
        help="log (replay), navsim-idm (NAVSIM's reactive IDM) or reactive (our IDM drivers); "
        "default: the suite's (navtest, mini: log; navhard: navsim-idm)."
    ),
]
ProtocolOption = Annotated[
    str | None,
    typer.Option(
        help="Pseudo mode: one-stage (navtest's) or two-stage (navhard's); default: the suite's. "
        "Closed loop always drives two stages."
    ),
]
RetryFailedOption = Annotated[
    bool,
    typer.Option(
        help="On resume, rerun every failed scene (agent_error and unchanged data_error too); "
        "sim_error, timeout and repaired data_error scenes are always rerun."
    ),
]
GpusPerWorkerOption = Annotated[
    float,
    typer.Option(
        min=0.0,
        help="Ray backend: GPUs each worker actor requests (0.5: two workers per GPU). "
        "The local backend places workers on the visible GPUs round robin by itself.",
    ),
]
StepScoresOption = Annotated[
    bool, typer.Option(help="Also score every closed-loop plan one-shot (diagnostics in the recordings).")
]


def score(
    agent: Annotated[str, typer.Option(help="Agent: a registry name (metis, pdm_closed, ...) or file.py:Class.")],
    suite: Annotated[str, typer.Option(help="Suite: mini, navtest, navhard, ...")] = "mini",
    checkpoint: Annotated[Path | None, typer.Option(help="Checkpoint directory (learned agents).")] = None,
    agent_option: AgentOptions = None,
    mode: Annotated[str, typer.Option(help="pseudo (NAVSIM one-shot) or closed-loop.")] = "closed-loop",
    traffic: TrafficOption = None,
    protocol: ProtocolOption = None,
    lqr: Annotated[str, typer.Option(help="Tracker velocity fit: navsim (as NAVSIM runs) or corrected.")] = "navsim",
    out: Annotated[Path | None, typer.Option(help="Run directory (default: runs/<agent>-<suite>-<mode>).")] = None,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes (or Ray actors).")] = 1,
    batch_size: Annotated[int, typer.Option(min=1, help="Scenes per worker stepped in lockstep.")] = 8,
    backend: Annotated[str, typer.Option(help="local or ray.")] = "local",
    address: Annotated[str | None, typer.Option(help="Ray cluster address (default: a private local Ray).")] = None,
    num_scenes: Annotated[int | None, typer.Option(min=1, help="Score only the first N scenes.")] = None,
    record: Annotated[bool, typer.Option(help="Write an MCAP recording per scene.")] = True,
    step_scores: StepScoresOption = False,
    step_timeout: Annotated[float, typer.Option(help="Seconds per planning call before its scenes time out.")] = 600.0,
    threads: Annotated[int, typer.Option(min=1, help="torch/BLAS threads per worker.")] = 1,
    gpus_per_worker: GpusPerWorkerOption = 0.0,
    root: Annotated[Path | None, typer.Option(help="Where suites live.")] = None,
    format: FormatOption = "table",
    retry_failed: RetryFailedOption = False,
) -> None:
    """Score an agent on every scene of a suite; rerun the same command to resume."""
    from metis_eval.runs.guard import RunLock, RunLockedError, run_dir_name

    run_dir = out or run_dir_name(agent, suite, mode)
    check_out_dir(run_dir, f"--out {run_dir}" if out is not None else f"the run directory {run_dir} (--out)")
    with contextlib.ExitStack() as held:
        try:  # before the harness is imported: a second process on the directory is refused at once
            held.enter_context(RunLock(run_dir))
        except (RunLockedError, OSError) as err:
            fail(message_of(err))
        config, execution = _configs(
            {
                "agent": agent,
                "suite": suite,
                "mode": mode,
                "traffic": traffic,
                "protocol": protocol,
                "lqr": lqr,
                "checkpoint": str(checkpoint) if checkpoint is not None else None,
                "agent_options": _agent_options(agent, agent_option),
                "root": str(root) if root is not None else None,
                "num_scenes": num_scenes,
                "record": record,
                "step_scores": step_scores,
                "step_timeout": step_timeout,
            },
            {
                "workers": workers,
                "batch_size": batch_size,
                "backend": backend,
                "address": address,
                "threads": threads,
                "gpus_per_worker": gpus_per_worker,
            },
        )
        result = execute(config, execution, run_dir, retry_failed=retry_failed)
    from metis_eval.report import after_run  # lazily: the report's imports are not start-up's

    console().print(Text(after_run(run_dir)))  # stderr: the rows are safe, a failed page is one line
    report(result, config, format, f"{agent} on {suite} ({config.label})")


def _configs(config: dict[str, Any], execution: dict[str, Any]) -> tuple[ScoreConfig, Execution]:
    """The run's config and execution from the command's options (a bad value is a one-line error)."""
    from metis_eval.runs.config import Execution, ScoreConfig

    try:
        return ScoreConfig(**config), Execution(**execution)
    except ValueError as err:
        fail(str(err))


def report(result, config: ScoreConfig, format: str, title: str) -> None:
    """Print the run's summary (table or JSON), then exit: 1 if every scene was the harness's failure.

    Raises:
        typer.Exit: Always; code 0, or 1 with one line naming the cause.
    """
    cause = harness_failure(result.summary)
    if format == "json":  # the failure goes into the one JSON document, not after it
        print_json(headline(result.summary, result, config) | ({"error": cause} if cause else {}))
    else:
        print_summary(result.summary, title, result)
    if cause is not None:
        fail(cause, code=1)  # after the outputs: the rows and the summary say which scenes were lost
    raise typer.Exit(0)


# A comma followed by KEY= starts another option, so `-o with_video=true,show_future=true` is two
# options; any other comma belongs to the value (`-o t5_path=/models/t5,small`).
_NEXT_OPTION = re.compile(r",(?=\s*[A-Za-z_][A-Za-z0-9_]*=)")


def _agent_options(agent: str, texts: list[str] | None) -> tuple[tuple[str, Any], ...]:
    """``-o KEY=VALUE`` options, typed by the agent's constructor and sorted.

    Typed here, before the run's config is made, so the config hash holds the values the agent
    gets (``-o with_video=yes`` and ``-o with_video=true`` are one run). A malformed option, one
    the agent does not take or a value of the wrong type is a one-line error.
    """
    from agents.registry import AgentOptionError, describe_agent
    from metis_eval.runs.config import parse_option

    given: dict[str, str] = {}  # key -> the option as typed, for messages
    values: dict[str, str] = {}
    for piece in (piece for text in texts or () for piece in _NEXT_OPTION.split(text)):
        try:
            key, value = parse_option(piece)
        except ValueError:
            fail(f"--agent-option {piece}: expected KEY=VALUE with a non-empty KEY")
        values[key], given[key] = value, piece
    if not values:
        return ()
    try:
        typed = describe_agent(agent, imports=False).check(values, text=True)
    except AgentOptionError as err:
        fail(f"--agent-option {given[err.key]}: {err}")
    except (KeyError, ValueError, OSError, ImportError, SyntaxError) as err:  # the agent spec itself
        fail(message_of(err))
    return tuple(sorted(typed.items()))


def _build_failure(err, config: ScoreConfig) -> str:
    """The error line for an agent its worker could not build, naming the option or checkpoint it refused."""

    def where(key: str) -> str:
        from agents.registry import shown

        if key == "checkpoint" and config.checkpoint is not None:
            return f"--checkpoint {config.checkpoint}"
        return f"--agent-option {key}={shown(dict(config.agent_options)[key])}"

    return build_error(err.cause, config, where)


def execute(config: ScoreConfig, execution: Execution, run_dir: Path, agent=None, retry_failed: bool = False):
    """Run with a progress bar (scenes/s and ETA); errors before the first scene exit with code 2."""
    from metis_eval.runs.execute import AgentBuildError, run, traffic_warning

    try:
        warning = traffic_warning(config)
    except (FileNotFoundError, KeyError, ValueError) as err:
        fail(message_of(err))
    if warning:
        console().print(Text(warning, style="yellow"))
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    start = time.perf_counter()
    with Progress(*columns, console=console(), transient=not sys.stderr.isatty()) as bar:
        # the description is rendered as markup: an agent path may hold brackets
        task = bar.add_task(escape(f"{config.agent} {config.suite} {config.mode}"), total=None, rate="")
        first: list[int] = []

        def progress(done: int, total: int) -> None:
            first.append(done) if not first else None
            elapsed = time.perf_counter() - start
            rate = (done - first[0]) / elapsed if elapsed > 0 else 0.0
            bar.update(task, completed=done, total=total, rate=f"{rate:.2f} scenes/s")

        try:
            result = run(config, execution, run_dir, progress=progress, agent=agent, retry_failed=retry_failed)
        except AgentBuildError as err:
            fail(_build_failure(err, config))
        except (ValueError, KeyError, OSError, RuntimeError) as err:
            fail(message_of(err))
    if result.skipped:
        console().print(Text(f"resumed: {result.skipped} scenes were already in {run_dir}"))
    if result.retried:
        console().print(Text(f"retried: {result.retried} scenes that had failed"))
    console().print(Text(f"rows and recordings in {run_dir}"))
    return result


def headline(summary: dict[str, Any], result=None, config: ScoreConfig | None = None) -> dict[str, Any]:
    """The JSON output: fractions in [0, 1], labelled with what was run."""
    out = {}
    if summary.get("task") == "walk":
        out = {k: v for k, v in summary.items()}
    elif config is not None:
        out |= {"mode": config.mode, "protocol": config.protocol, "traffic": config.traffic, "lqr": config.lqr}
    if summary.get("task") != "walk":
        out |= {k: summary[k] for k in ("epdms", "pdms", "coverage", "num_scenes", "outcomes", "subscores")}
        out |= {k: summary[k] for k in ("stages", "by_type", "failed")}
    if result is not None:
        out |= {"run_dir": str(result.run_dir), "config_hash": result.config_hash, "resumed_scenes": result.skipped}
        out["retried_scenes"] = result.retried
    return out


def print_summary(summary: dict[str, Any], title: str, result=None) -> None:
    """Headline, per-stage and per-type tables (values x 100); a walking run's CityWalker table or rates."""
    from metis_eval.rollout.results import HEADLINE

    out = _stdout()
    if summary.get("task") == "walk":
        _print_walk_summary(out, summary, title, result.agent_name if result is not None else title.split(" on ")[0])
        return
    pct = lambda v: f"{100 * v:.1f}"  # noqa: E731
    coverage = f"{round(summary['coverage'] * summary['num_scenes'])}/{summary['num_scenes']}"
    table = Table("EPDMS", "PDMS", "coverage", *[k.upper() for k in HEADLINE], title=Text(printable(title)))
    table.add_row(
        pct(summary["epdms"]), pct(summary["pdms"]), coverage, *[pct(summary["subscores"][k]) for k in HEADLINE]
    )
    out.print(table)
    stages = Table("stage", "EPDMS (scored scenes)", title="per stage")
    for stage, value in summary["stages"].items():
        stages.add_row(Text(stage), pct(value))
    types = Table("scenario type", "scenes", "EPDMS", title="per scenario type")
    for kind, row in summary["by_type"].items():
        types.add_row(Text(kind), str(row["num_scenes"]), pct(row["epdms"]))
    out.print(stages, types)
    outcomes = ", ".join(f"{k} {v}" for k, v in summary["outcomes"].items() if v)
    out.print(f"outcomes: {outcomes}   (a scene that did not score counts as 0)")
    for row in summary["failed"]:  # scene ids and error messages are data: never parsed as markup
        out.print(
            Text.assemble("  ", (row["outcome"], "red"), f" {printable(row['scene_id'])}: {printable(row['error'])}")
        )


def _print_walk_summary(out: Console, summary: dict[str, Any], title: str, agent: str) -> None:
    from metis_eval.walking.run import summary_markdown

    out.print(Text(f"## {title}\n\n{summary_markdown(agent, summary)}"))
    outcomes = ", ".join(f"{k} {v}" for k, v in summary["outcomes"].items() if v)
    out.print(Text(f"outcomes: {outcomes} (a failed walk stands still in open loop, arrives nowhere in closed loop)"))
    for row in summary["failed"]:
        out.print(
            Text.assemble("  ", (row["outcome"], "red"), f" {printable(row['scene_id'])}: {printable(row['error'])}")
        )


def verify(
    run_dir: Annotated[Path, typer.Argument(help="A run directory (holds results.sqlite).")],
    rescore: Annotated[bool, typer.Option(help="Also re-score every row's MCAP recording.")] = False,
    format: FormatOption = "table",
) -> None:
    """Check a run: row digests, the headline recomputed from the rows, and (--rescore) the MCAPs."""
    from metis_eval.runs.verify import verify_run

    store = run_dir / "results.sqlite"
    if not (store.is_symlink() or store.exists()):  # a link is the store's own refusal, below
        fail(f"{run_dir}: no results.sqlite (not a run directory)")
    try:
        report = verify_run(run_dir, rescore=rescore)
    except (ValueError, OSError) as err:
        fail(message_of(err))
    if format == "json":
        print_json(report)
    else:
        out = _stdout()
        for run in report["runs"]:
            state = ("ok", "green") if run["ok"] else ("FAILED", "red")
            facts = printable(
                f" {run['config_hash'][:12]} {run['agent']} {run['suite']} {run['mode']}: {run['checked']}"
            )
            out.print(Text.assemble(state, facts))
            for problem in run["problems"]:
                out.print(Text(f"  {printable(problem)}", style="red"))
    raise typer.Exit(0 if report["ok"] else 1)
