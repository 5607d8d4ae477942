"""``metis-eval replay FILE.mcap``: summarise, re-score and render a recorded rollout."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table

from metis_eval.recording import Recording, read_recording, rescore, step_scores
from metis_eval.rollout import HEADLINE
from scenarios.mcap_util import McapFileError

console = Console(stderr=True, soft_wrap=True)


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
    format: Annotated[str, typer.Option(help="table or json.")] = "table",
) -> None:
    """Print a recording's scene, agent, outcome and scores; optionally re-score and render it."""
    if format not in ("table", "json"):
        raise typer.BadParameter(f"expected 'table' or 'json', got {format!r}", param_hint="--format")
    try:
        recording = read_recording(file, strict=not tolerant, images=render is not None)
    except McapFileError as err:
        console.print(f"[red]error:[/] {err}")
        raise typer.Exit(2) from None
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
            console.print(f"[red]error:[/] {err}")
            raise typer.Exit(2) from None
    if render is not None:
        _render(recording, render)
        summary["render"] = str(render)
    if format == "json":
        typer.echo(json.dumps(summary, indent=1))
    else:
        _print(summary)
    raise typer.Exit(code)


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
    out = Console(width=None if sys.stdout.isatty() else 140)
    status = "complete" if summary["complete"] else f"[yellow]truncated, {summary['lost_bytes']} bytes lost[/]"
    out.print(
        f"[bold]{summary['scene_id']}[/] ({summary['scenario_type']}, suite {summary['suite'] or '?'}) "
        f"{summary['mode']}, {summary['traffic']} traffic: agent [bold]{summary['agent']}[/]; "
        f"{summary['plans']} plans, {summary['camera_frames']} camera frames; {status}"
    )
    outcome = summary["outcome"]
    line = f"outcome: {outcome}"
    if summary["epdms"] is not None:
        line += f"   EPDMS {100 * summary['epdms']:.1f}   PDMS {100 * summary['pdms']:.1f}"
    out.print(line + (f"   [red]{summary['error']}[/]" if summary["error"] else ""))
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
    if "rescore" in summary:
        found = summary["rescore"]
        if found["ok"]:
            out.print(f"[green]rescore: all {found['checked']} recorded values reproduced exactly[/]")
        else:
            out.print(f"[red]rescore: {len(found['differences'])} difference(s); first: {found['differences'][0]}[/]")
    if "render" in summary:
        out.print(f"wrote {summary['render']}")


def _render(recording: Recording, path: Path) -> None:
    from metis_eval.recording.render import render

    columns = (TextColumn("[bold]rendering"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("render", total=None)
        try:
            render(recording, path, progress=lambda done, total: bar.update(task, completed=done, total=total))
        except ValueError as err:
            console.print(f"[red]error:[/] {err}")
            raise typer.Exit(2) from None
