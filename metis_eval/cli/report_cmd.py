"""``metis-eval report RUN_DIR``: rebuild a run directory's ``report.html`` and scene pages."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Annotated

import typer


def report(
    run_dir: Annotated[Path, typer.Argument(help="A run directory (holds results.sqlite).")],
    force: Annotated[
        bool, typer.Option(help="Rebuild every scene page, even those made from the same recording.")
    ] = False,
) -> None:
    """Write RUN_DIR/report.html and RUN_DIR/scenes/*.html (self-contained pages to open in a browser)."""
    from rich.text import Text

    from metis_eval.cli.errors import console, fail, message_of
    from metis_eval.report import write_run_report

    if not (run_dir / "results.sqlite").is_file():
        fail(f"{run_dir}: no results.sqlite (not a run directory)")
    try:
        path = write_run_report(run_dir, force=force)
    except (ValueError, OSError, sqlite3.Error) as err:
        fail(message_of(err))
    console().print(Text(f"report: {path}"))
