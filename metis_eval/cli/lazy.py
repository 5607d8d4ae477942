"""The top-level command group, which imports a subcommand's module only when that command runs.

``metis-eval --help`` lists every command from :data:`COMMANDS` (its name, where it lives and
its one-line help) without importing any of them: the command modules pull in rich's progress
bars and tables, and the commands' options cost typer an inspection of each signature. A test
(``tests/metis_eval/test_cli_startup.py``) holds each one-line help equal to the help typer
derives from the command itself, so the table cannot drift from the commands.

Every command's refusals are one ``error:`` line (:mod:`metis_eval.cli.errors`): the group also
prints so what click refuses before a command runs (a value out of an option's range, an unknown
option, a missing argument) and the library's refused inputs a command lets through
(:data:`metis_eval.cli.errors.REFUSED_INPUTS`), never click's usage box or a traceback.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Iterator
from dataclasses import dataclass
from difflib import get_close_matches
from typing import Any

import typer
import typer.main
from typer._click import Command, HelpFormatter  # the click that typer vendors (>= 0.26)
from typer._click.exceptions import ClickException, NoArgsIsHelpError, UsageError
from typer.core import TyperGroup

from metis_eval.cli.errors import fail, message_of, refused_input, usage_failure


@dataclass(frozen=True)
class LazyCommand:
    """One subcommand: its callable or typer app, as ``module:attribute``, and its one-line help."""

    target: str
    short_help: str


COMMANDS: dict[str, LazyCommand] = {
    "scenarios": LazyCommand("metis_eval.cli.scenarios_cmd:app", "Generate, list and inspect scenario suites."),
    "agents": LazyCommand(
        "metis_eval.cli.agents_cmd:app", "List the agents and the options each takes (score -o KEY=VALUE)."
    ),
    "train": LazyCommand(
        "metis_eval.cli.train_cmd:train", "Train a Metis checkpoint (safetensors + JSON) on a scenario suite."
    ),
    "score": LazyCommand(
        "metis_eval.cli.score_cmd:score", "Score an agent on every scene of a suite; rerun the same command to resume."
    ),
    "verify": LazyCommand(
        "metis_eval.cli.score_cmd:verify",
        "Check a run: row digests, the headline recomputed from the rows, and (--rescore) the MCAPs.",
    ),
    "replay": LazyCommand(
        "metis_eval.cli.replay_cmd:replay",
        "Print a recording's scene, agent, outcome and scores; optionally re-score and render it.",
    ),
    "leaderboard": LazyCommand(
        "metis_eval.cli.leaderboard_cmd:leaderboard",
        "Score every entry x suite x mode (resumable), then write leaderboard.{md,csv,json,html}.",
    ),
    "report": LazyCommand(
        "metis_eval.cli.report_cmd:report",
        "Write RUN_DIR/report.html and RUN_DIR/scenes/*.html (self-contained pages to open in a browser).",
    ),
    "ablation": LazyCommand(
        "metis_eval.cli.ablation_cmd:ablation",
        "Train the variants (resumable), score them as a leaderboard, write ablation.{md,json}.",
    ),
}


def load_command(name: str) -> Command:
    """The click command for ``COMMANDS[name]``: its module imported, its typer app or function converted.

    Raises:
        KeyError: ``name`` is not in :data:`COMMANDS`.
    """
    module_name, attribute = COMMANDS[name].target.split(":")
    target = getattr(importlib.import_module(module_name), attribute)
    # Converted as a member of a throwaway app, exactly as app.add_typer / app.command would
    # convert it (no completion options of its own).
    holder = typer.Typer(add_completion=False)
    if isinstance(target, typer.Typer):
        holder.add_typer(target, name=name)
        return typer.main.get_command(holder).commands[name]
    holder.command(name)(target)
    return typer.main.get_command(holder)


@contextlib.contextmanager
def one_line_errors() -> Iterator[None]:
    """Turn click's refusals and the library's refused inputs into one ``error:`` line and an exit code.

    ``no_args_is_help`` is left to click: it prints the help, which is what was asked for.

    Raises:
        typer.Exit: For a refusal (click's exit code, 2 for a usage error; 2 for a refused input).
    """
    try:
        yield
    except NoArgsIsHelpError:
        raise
    except ClickException as err:
        usage_failure(err)
    except Exception as err:
        if not refused_input(err):
            raise  # a bug: its traceback is what helps
        fail(message_of(err))


class LazyGroup(TyperGroup):
    """A typer group whose commands in :data:`COMMANDS` are loaded on first use.

    Its parsing and its commands run under :func:`one_line_errors`.
    """

    def make_context(self, info_name: str | None, args: list[str], parent=None, **extra: Any) -> typer.Context:
        """As click's, with a refused option or argument of the group itself as one error line."""
        with one_line_errors():
            return super().make_context(info_name, args, parent, **extra)

    def invoke(self, ctx: typer.Context) -> Any:
        """As click's, with whatever the subcommand refuses as one error line."""
        with one_line_errors():
            return super().invoke(ctx)

    def list_commands(self, ctx: typer.Context) -> list[str]:
        """The lazy commands in table order, then the ones registered on the group itself."""
        return list(COMMANDS) + [name for name in super().list_commands(ctx) if name not in COMMANDS]

    def get_command(self, ctx: typer.Context, cmd_name: str) -> Command | None:
        """The command called ``cmd_name``, imported now if it is a lazy one (and kept)."""
        if cmd_name in COMMANDS and cmd_name not in self.commands:
            self.add_command(load_command(cmd_name), cmd_name)
        return super().get_command(ctx, cmd_name)

    def format_commands(self, ctx: typer.Context, formatter: HelpFormatter) -> None:
        """The command list of ``--help`` from the table: no command module is imported for it."""
        rows = [(name, entry.short_help) for name, entry in COMMANDS.items()]
        rows += [(name, self.commands[name].get_short_help_str()) for name in super().list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def resolve_command(self, ctx: typer.Context, args: list[str]) -> tuple:
        """As typer's, with "did you mean" drawn from every command, loaded or not."""
        try:
            return super().resolve_command(ctx, args)
        except UsageError as err:
            matches = get_close_matches(args[0], self.list_commands(ctx)) if args else []
            if matches and "Did you mean" not in err.message:
                err.message = f"{err.message.rstrip('.')}. Did you mean {', '.join(map(repr, matches))}?"
            raise
