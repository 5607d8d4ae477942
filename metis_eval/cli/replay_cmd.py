"""``metis-eval replay FILE.mcap``: summarise, re-score and render a recorded rollout.

The recording reader and the scorer are imported inside the command, so that importing this
module (``metis-eval --help`` does) costs nothing.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table
from rich.text import Text

from metis_eval.cli.errors import FormatOption, check_out_file, console, fail, print_json
from metis_eval.text import printable_data

if TYPE_CHECKING:
    from metis_eval.recording import Recording


def replay(
    file: Annotated[Path, typer.Argument(help="A recording (.mcap, or a .mcap.part left by a killed run).")],
    rescore_: Annotated[
        bool,
        typer.Option(
            "--rescore",
            help="Recompute every score from the recorded states; exit 1 naming the first difference.",
        ),
    ] = False,
    render: Annotated[
        Path | None, typer.Option(help="Write a top-down animation (.gif, .mp4) or picture (.png).")
    ] = None,
    tolerant: Annotated[bool, typer.Option(help="Recover what a truncated file holds instead of refusing it.")] = False,
    step_scores_: Annotated[
        bool,
        typer.Option("--step-scores", help="Score every closed-loop plan one-shot from where it was issued."),
    ] = False,
    format: FormatOption = "table",
) -> None:
    """Print a recording's scene, agent, outcome and scores; optionally re-score and render it."""
    from metis_eval.recording import rescore, step_scores
    from metis_eval.walking.record import is_walk_recording

    if render is not None:
        check_out_file(render, f"--render {render}")  # before reading: a bad target fails at once
    if not file.is_dir() and is_walk_recording(file):
        if step_scores_ or tolerant:
            fail(f"{file}: a walk recording: --step-scores and --tolerant read driving recordings only")
        _replay_walk(file, rescore_, format, render)
    recording = _read(file, tolerant, images=render is not None)
    summary = summarize(recording)
    code = 0
    if rescore_:
        if recording.result is None:
            summary["rescore"] = {"ok": False, "differences": ["the file ends before the scene's result"]}
            code = 1
        else:
            found = rescore(recording)
            summary["rescore"] = {"ok": found.ok, "checked": found.checked, "differences": list(found.differences)}
            code = 0 if found.ok else 1
    if step_scores_:
        try:
            summary["step_scores"] = step_scores(recording)
        except ValueError as err:
            fail(str(err))
    if render is not None:
        _render(recording, render)
        summary["render"] = str(render)
    if format == "json":
        print_json(summary)
    else:
        _print(printable_data(summary))  # what the file says is data: no control character reaches the terminal
    raise typer.Exit(code)


def _replay_walk(file: Path, rescore_: bool, format: str, render: Path | None) -> None:
    """A walk recording: its scene, agent and scores; ``--rescore`` recomputes them from the file.

    ``--render`` draws one picture of the walk (:mod:`metis_eval.walking.render`); animations
    (.gif, .mp4) are for driving recordings.

    Raises:
        typer.Exit: 0, or 1 when re-scoring finds a difference or the file cannot be read.
    """
    from metis_eval.walking.record import read_walk, rescore_walk, walk_summary
    from scenarios.mcap_util import McapFileError

    try:
        recording = read_walk(file)
        summary = walk_summary(recording)
        code = 0
        if rescore_:
            found = rescore_walk(recording)
            summary["rescore"] = {"ok": found.ok, "differences": list(found.mismatches)}
            code = 0 if found.ok else 1
    except (McapFileError, ValueError) as err:
        fail(str(err))
    if render is not None:
        if render.suffix.lower() in (".gif", ".mp4"):
            fail(f"--render {render}: a walk recording renders to a picture (.png, .svg, .pdf), not an animation")
        from metis_eval.walking.render import render_walk

        summary["render"] = str(render_walk(recording, render))
    if format == "json":
        print_json(summary)
    else:
        _print_walk(printable_data(summary))
    raise typer.Exit(code)


def _print_walk(summary: dict[str, Any]) -> None:
    out = Console(width=None if sys.stdout.isatty() else 140)
    out.print(
        Text.assemble(
            (str(summary["scene_id"]), "bold"),
            f" (suite {summary['suite'] or '?'}) {summary['mode']}: walker ",
            (str(summary["agent"]), "bold"),
            f"; {summary['plans']} plans, {summary['camera_frames']} camera frames",
        )
    )
    out.print(Text("   ".join(f"{k} {v}" for k, v in summary["scores"].items())))
    if "rescore" in summary:
        found = summary["rescore"]
        if found["ok"]:
            out.print(Text("rescore: every recorded value reproduced exactly", "green"))
        else:
            out.print(
                Text(f"rescore: {len(found['differences'])} difference(s); first: {found['differences'][0]}", "red")
            )


def _read(file: Path, tolerant: bool, images: bool) -> Recording:
    """Read the recording; a directory, an unreadable or a damaged file is a one-line error."""
    from metis_eval.recording import read_recording
    from scenarios.mcap_util import McapFileError

    if file.is_dir():
        fail(f"{file}: expected a recording file (.mcap), found a directory")
    try:
        return read_recording(file, strict=not tolerant, images=images)
    except McapFileError as err:
        hint = "; rerun with --tolerant to recover its complete chunks" if err.truncated and not tolerant else ""
        fail(f"{err}{hint}")
    except OSError as err:
        fail(f"{file}: expected a readable recording file, but reading it failed ({err.strerror or err})")


def summarize(recording: Recording) -> dict[str, Any]:
    """The recording's summary as JSON data."""
    header = recording.header
    out: dict[str, Any] = {
        "file": str(recording.path),
        "scene_id": header["scene_id"],
        "scenario_type": header["scenario_type"],
        "suite": header["suite"],
        "mode": header["mode"],
        "traffic": header["traffic"],
        "agent": header["agent"],
        "agent_options": header["agent_options"],
        "checkpoint_sha256": header["checkpoint_sha256"],
        "evaluator_version": header["evaluator_version"],
        "complete": recording.complete,
        "lost_bytes": recording.lost_bytes,
        "plans": len(recording.steps) or len(recording.frames),
        "camera_frames": recording.num_images,
    }
    result = recording.result
    out["outcome"] = result["outcome"] if result else "unfinished"
    out["error"] = result["error"] if result else ""
    out["epdms"] = result["epdms"] if result else None
    out["pdms"] = result["pdms"] if result else None
    out["stages"] = result["stages"] if result else []
    return out


def _print(summary: dict[str, Any]) -> None:
    """The summary as text; every value from the recording is printed as text, never as markup."""
    out = Console(width=None if sys.stdout.isatty() else 140)
    status = (
        Text("complete") if summary["complete"] else Text(f"truncated, {summary['lost_bytes']} bytes lost", "yellow")
    )
    out.print(
        Text.assemble(
            (str(summary["scene_id"]), "bold"),
            f" ({summary['scenario_type']}, suite {summary['suite'] or '?'}) "
            f"{summary['mode']}, {summary['traffic']} traffic: agent ",
            (str(summary["agent"]), "bold"),
            f"; {summary['plans']} plans, {summary['camera_frames']} camera frames; ",
            status,
        )
    )
    line = Text(f"outcome: {summary['outcome']}")
    if summary["epdms"] is not None:
        line.append(f"   EPDMS {100 * summary['epdms']:.1f}   PDMS {100 * summary['pdms']:.1f}")
    if summary["error"]:
        line.append(f"   {summary['error']}", "red")
    out.print(line)
    _print_tables(out, summary)
    if "rescore" in summary:
        found = summary["rescore"]
        if found["ok"]:
            out.print(Text(f"rescore: all {found['checked']} recorded values reproduced exactly", "green"))
        else:
            first = found["differences"][0]
            out.print(Text(f"rescore: {len(found['differences'])} difference(s); first: {first}", "red"))
    if "render" in summary:
        out.print(Text(f"wrote {summary['render']}"))


def _print_tables(out: Console, summary: dict[str, Any]) -> None:
    """The per-stage scores and (``--step-scores``) the one-shot score of every plan."""
    from metis_eval.rollout.results import HEADLINE

    if summary["stages"]:
        table = Table("stage", "EPDMS", "PDMS", *HEADLINE)
        for s in summary["stages"]:
            cells = [f"{100 * s['subscores'][k]:.1f}" if k in s["subscores"] else "-" for k in HEADLINE]
            table.add_row(str(s["stage"]), f"{100 * s['epdms']:.1f}", f"{100 * s['pdms']:.1f}", *cells)
        out.print(table)
    if "step_scores" in summary:
        table = Table("stage", "step", "EPDMS", *HEADLINE, title="one-shot score of every plan")
        for row in summary["step_scores"]:
            cells = [f"{100 * row['subscores'][k]:.1f}" if k in row["subscores"] else "-" for k in HEADLINE]
            table.add_row(str(row["stage"]), str(row["step"]), f"{100 * row['epdms']:.1f}", *cells)
        out.print(table)


def _render(recording: Recording, path: Path) -> None:
    from metis_eval.recording.render import render

    columns = (TextColumn("[bold]rendering"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, console=console(), transient=True) as bar:
        task = bar.add_task("render", total=None)
        try:
            render(recording, path, progress=lambda done, total: bar.update(task, completed=done, total=total))
        except ValueError as err:
            fail(str(err))
        except OSError as err:  # the folder was checked; this is a failure while writing (disk full, ...)
            fail(f"--render {path}: writing failed ({err.strerror or err})")
