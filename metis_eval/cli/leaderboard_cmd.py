"""``metis-eval leaderboard CONFIG.toml``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from metis_eval.leaderboard import LeaderboardConfigError, load_leaderboard, run_leaderboard

console = Console(stderr=True, soft_wrap=True)


def leaderboard(
    config: Annotated[Path, typer.Argument(help="Leaderboard TOML (see configs/demo.toml).")],
    out: Annotated[Path | None, typer.Option(help="Output directory (default: the config's 'out').")] = None,
) -> None:
    """Score every entry x suite x mode (resumable), then write leaderboard.{md,csv,json,html}."""
    try:
        board = load_leaderboard(config)
    except LeaderboardConfigError as err:
        console.print(f"[red]error:[/] {err}")
        raise typer.Exit(2) from None
    if out is not None:
        import dataclasses

        board = dataclasses.replace(board, out=out)
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=not sys.stderr.isatty()) as bar:
        tasks: dict[str, int] = {}

        def progress(label: str, done: int, total: int) -> None:
            if label not in tasks:
                tasks[label] = bar.add_task(label, total=total)
            bar.update(tasks[label], completed=done, total=total)
            if not sys.stderr.isatty() and done == total:
                console.print(f"done: {label} ({total} scenes)")

        try:
            _cells, paths = run_leaderboard(board, progress)
        except (ValueError, KeyError, FileNotFoundError, RuntimeError) as err:
            console.print(f"[red]error:[/] {err}")
            raise typer.Exit(2) from None
    typer.echo(paths["md"].read_text())
    console.print("wrote " + ", ".join(str(p) for p in paths.values()))
