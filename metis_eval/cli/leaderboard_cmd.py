"""``metis-eval leaderboard CONFIG.toml``.

``metis_eval.leaderboard`` (the harness, the scorer) is imported inside the command, so that
importing this module (``metis-eval --help`` does) costs nothing.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.text import Text

from metis_eval.cli.errors import build_error, check_out_dir, console, error_line, fail, harness_failure, message_of
from metis_eval.cli.score_cmd import RetryFailedOption
from metis_eval.text import printable

if TYPE_CHECKING:
    from metis_eval.leaderboard import EntryError, Leaderboard


def leaderboard(
    config: Annotated[Path, typer.Argument(help="Leaderboard TOML (see configs/demo.toml).")],
    out: Annotated[Path | None, typer.Option(help="Output directory (default: the config's 'out').")] = None,
    retry_failed: RetryFailedOption = False,
) -> None:
    """Score every entry x suite x mode (resumable), then write leaderboard.{md,csv,json,html}."""
    from metis_eval.leaderboard import LeaderboardConfigError, load_leaderboard

    try:
        board = load_leaderboard(config, out=out)
    except LeaderboardConfigError as err:
        fail(str(err))
    check_out_dir(board.out, f"--out {board.out}" if out is not None else f"{config}: out {board.out}")
    cells, paths = _run(board, config, retry_failed)
    typer.echo(paths["md"].read_text())
    console().print(Text("wrote " + ", ".join(str(p) for p in paths.values())))
    _exit(cells)


@contextlib.contextmanager
def cell_progress() -> Iterator[Callable[[str, int, int], None]]:
    """A cell-progress callback: a bar per cell on a terminal, a line per finished cell in a log file."""
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console(), transient=not sys.stderr.isatty()) as bar:
        tasks: dict[str, int] = {}

        def progress(label: str, done: int, total: int) -> None:
            if label not in tasks:
                tasks[label] = bar.add_task(escape(printable(label)), total=total)  # entry names are data
            bar.update(tasks[label], completed=done, total=total)
            if not sys.stderr.isatty() and done == total:
                console().print(Text(f"done: {printable(label)} ({total} scenes)"))

        yield progress


def _run(board: Leaderboard, config: Path, retry_failed: bool) -> tuple[list[dict[str, Any]], dict[str, Path]]:
    """Run every cell with a progress bar per cell; a cell that cannot start is a one-line error."""
    from metis_eval.leaderboard import EntryError, run_leaderboard
    from metis_eval.runs.execute import traffic_warning

    warned = set()
    for _, _, _, cell in board.cells():
        if (cell.suite, cell.traffic) in warned:
            continue
        warned.add((cell.suite, cell.traffic))
        with contextlib.suppress(FileNotFoundError, KeyError, ValueError):  # a missing suite fails its cell below
            warning = traffic_warning(cell)
            if warning:
                console().print(Text(warning, style="yellow"))
    with cell_progress() as progress:
        try:
            return run_leaderboard(board, progress, retry_failed=retry_failed)
        except EntryError as err:
            fail(printable(_entry_error(board, config, err)))  # the agent's own exception text
        except (ValueError, KeyError, OSError, RuntimeError) as err:
            fail(printable(message_of(err)))


def _entry_error(board: Leaderboard, config: Path, err: EntryError) -> str:
    """The error line for an entry whose agent could not be built, naming its field in the config."""
    entry = err.entry
    field = f"{config}: entries[{board.entries.index(entry)}]"

    def where(key: str) -> str:
        if key == "checkpoint" and entry.checkpoint is not None:
            return f"{field}.checkpoint = {entry.checkpoint!r} (entry {entry.name!r})"
        return f"{field}.options.{key} = {dict(entry.options)[key]!r} (entry {entry.name!r})"

    return build_error(err.cause, err.config, where, subject=f"{field} (entry {entry.name!r})")


def _exit(cells: list[dict[str, Any]]) -> None:
    """Exit 0, or 1 with one line per cell whose every scene was the harness's own failure.

    Raises:
        typer.Exit: Always.
    """
    failures = [(cell, harness_failure(cell["summary"])) for cell in cells]
    failures = [(cell, cause) for cell, cause in failures if cause is not None]
    for cell, cause in failures:
        error_line(printable(f"{cell['entry']} / {cell['suite']} / {cell['mode']}: {cause}"))
    raise typer.Exit(1 if failures else 0)
