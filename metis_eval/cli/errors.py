"""What every command prints when it refuses to run or fails: one line on stderr, then an exit code.

Messages carry data (paths, scene ids, agent names, exception text), so they are printed as
``rich.text.Text``, never parsed as console markup: a ``[/]`` in an error must not crash the
command, and a ``[step 5]`` must not vanish.

A command run with ``--format json`` (:data:`FormatOption`) also reports its failure on stdout,
as one JSON object ``{"error": "..."}``, unless it already printed its JSON result: a script
reading stdout always gets exactly one JSON document.
"""

from __future__ import annotations

import contextvars
import functools
import json
import os
import re
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer

if TYPE_CHECKING:
    from rich.console import Console
    from typer._click.exceptions import ClickException


# The one stderr console of the CLI: progress bars and error lines share it, so an error printed
# while a bar is live lands above the bar instead of being overdrawn by it.
@functools.cache
def console() -> Console:
    """The CLI's stderr console, made on first use (rich is imported then: a list command needs none)."""
    from rich.console import Console

    return Console(stderr=True, soft_wrap=True)


SIM_ERROR = "sim_error"


FORMATS = ("table", "json")
# What this invocation asked for and printed: set by the --format callback and cleared when the
# command's context closes, so one command's --format never leaks into the next command run in
# the same process (tests, CliRunner).
_OUTPUT: contextvars.ContextVar[dict[str, bool] | None] = contextvars.ContextVar("metis_eval_output", default=None)


def one_of(values: Sequence[str]) -> str:
    """Choices as a message lists them: ``a``, ``a or b``, ``a, b or c`` (never a tuple's repr)."""
    values = [str(v) for v in values]
    return " or ".join(values) if len(values) < 3 else f"{', '.join(values[:-1])} or {values[-1]}"


def _check_format(ctx: typer.Context, value: str) -> str:
    """The ``--format`` callback: refuse anything but table or json, and remember json for :func:`fail`."""
    _OUTPUT.set({"json": value == "json", "printed": False})
    ctx.call_on_close(lambda: _OUTPUT.set(None))
    if value not in FORMATS:
        fail(f"--format {value}: expected {one_of(FORMATS)}")
    return value


FormatOption = Annotated[str, typer.Option(help="table or json.", callback=_check_format)]


def print_json(data: Any) -> None:
    """Print a command's JSON result on stdout (after it, :func:`fail` adds no second document)."""
    state = _OUTPUT.get()
    if state is not None:
        state["printed"] = True
    typer.echo(json.dumps(data, indent=1))


def _folded(message: str) -> str:
    return " ".join(part.strip() for part in str(message).splitlines() if part.strip())


def error_line(message: str) -> None:
    """Print ``error: <message>`` on stderr as exactly one line (newlines in the message are folded)."""
    from rich.text import Text

    from metis_eval.text import printable

    # Folded first (a message's own newlines become one line), then every control character the
    # data may hold (an agent's error with escape sequences) is written visibly, never sent raw.
    console().print(Text.assemble(("error:", "bold red"), " ", printable(_folded(message))))


def fail(message: str, code: int = 2) -> NoReturn:
    """Print one error line (:func:`error_line`), and ``{"error": ...}`` on stdout under ``--format json``; exit.

    Args:
        message: What was wrong: the option or file, what was expected and what was found.
        code: The exit status: 2 for input the command refuses, 1 for a run that failed.

    Raises:
        typer.Exit: Always.
    """
    error_line(message)
    state = _OUTPUT.get()
    if state is not None and state["json"] and not state["printed"]:
        print_json({"error": _folded(message)})
    raise typer.Exit(code)


def usage_failure(err: ClickException) -> NoReturn:
    """Report an option or argument click refused (a range, a type, an unknown option) as :func:`fail` does.

    One ``error:`` line with click's own message and where help is, instead of click's usage
    box; the exit code is click's (2 for a usage error).

    Raises:
        typer.Exit: Always.
    """
    message = err.format_message()
    ctx = getattr(err, "ctx", None)
    if ctx is not None and ctx.command.get_help_option(ctx) is not None:
        message = f"{message.rstrip().rstrip('.')} (see '{ctx.command_path} {ctx.help_option_names[0]}')"
    try:
        fail(message, err.exit_code)
    finally:
        # A refused option never reaches the command, whose context would forget its --format
        # on closing: forget it here, so the next command run in this process starts clean.
        _OUTPUT.set(None)


# Errors of the library that mean "this input cannot be used" and name the file and the problem,
# which a command may let through: the command group prints them as one line (exit 2), as
# :func:`fail` would, rather than as a traceback. Listed as (module, class) so that nothing is
# imported to check: an error of a module that was never imported cannot have been raised.
REFUSED_INPUTS = (("metis_eval.runs.store", "ResultStoreError"),)


def refused_input(err: BaseException) -> bool:
    """Whether ``err`` is one of :data:`REFUSED_INPUTS`."""
    for module_name, class_name in REFUSED_INPUTS:
        kind = getattr(sys.modules.get(module_name), class_name, None)
        if kind is not None and isinstance(err, kind):
            return True
    return False


def message_of(err: BaseException) -> str:
    """An exception's message as a user reads it (a ``KeyError``'s without the quotes ``str`` adds)."""
    if isinstance(err, KeyError) and err.args:
        return str(err.args[0])
    return str(err)


def _write_probe(directory: Path) -> OSError | None:
    """Create and delete a file in ``directory``; the error if that fails.

    A real write, not ``os.access``: root passes every permission check that ``os.access``
    makes, yet still cannot write to a read-only mount or an immutable directory.
    """
    try:
        fd, name = tempfile.mkstemp(prefix=".metis-eval-write-probe-", dir=directory)
    except OSError as err:
        return err
    os.close(fd)
    os.unlink(name)
    return None


def _existing_ancestor(path: Path, what: str) -> Path:
    """The nearest existing directory at or above ``path``; fails if a file is in the way."""
    for candidate in (path, *path.parents):
        if candidate.is_dir():
            return candidate
        if candidate.exists() or candidate.is_symlink():
            kind = "a file" if candidate.is_file() else "something that is not a directory"
            if candidate == path:
                fail(f"{what}: expected a directory, found {kind}")
            fail(f"{what}: expected a directory, but {candidate} is {kind}")
    fail(f"{what}: expected a directory, but none of the folders above it exists")  # a deleted working directory


def check_out_dir(path: Path, what: str, expected: str = "a writable directory") -> None:
    """Refuse an output directory that is a file, lies under a file, or cannot be written.

    Nothing is created: the run creates the directory itself once everything else checked out.

    Args:
        path: The directory a command will write into.
        what: How the message names it, e.g. ``--out runs/x``.
        expected: What the message says was expected.
    """
    ancestor = _existing_ancestor(path, what)
    err = _write_probe(ancestor)
    if err is not None:
        fail(f"{what}: expected {expected}, but {ancestor} cannot be written ({err.strerror or err})")


def check_out_file(path: Path, what: str) -> None:
    """Refuse an output file that is a directory, lies under a file, or whose folder cannot be written.

    Args:
        path: The file a command will write.
        what: How the message names it, e.g. ``--render out/cut_in.gif``.
    """
    if path.is_dir():
        fail(f"{what}: expected a file to write, found a directory")
    check_out_dir(path.parent, what, expected="a file in a writable directory")


_UNEXPECTED = re.compile(r"unexpected keyword argument '([^']+)'")


def rejected_keyword(err: TypeError, given: Sequence[str]) -> str | None:
    """The keyword an agent's constructor refused, from its ``TypeError``; None if it is another error.

    Args:
        err: What building the agent raised.
        given: The keywords it was built with, in the order the user gave them.
    """
    text = str(err)
    found = _UNEXPECTED.search(text)
    if found and found.group(1) in given:
        return found.group(1)
    # "ConstantVelocityAgent() takes no arguments": every keyword is refused, name the first
    if "takes no arguments" in text and given:
        return given[0]
    return None


def build_error(err: Exception, config: Any, where: Callable[[str], str], subject: str = "") -> str:
    """The error line for an agent that could not be built, naming the option it refused.

    Args:
        err: What building the agent raised.
        config: The run's ``ScoreConfig`` (agent, checkpoint, options).
        where: Names a keyword as the user gave it (``"checkpoint"`` or an option key), e.g.
            ``--checkpoint /x`` on the command line, ``entries[1].options.steps`` in a config.
        subject: What any other failure is about (prefixed to its message), e.g. the entry.
    """
    from agents.registry import AgentOptionError

    if isinstance(err, AgentOptionError):  # refused before the constructor ran; the message says why
        return f"{where(err.key)}: {err}"
    given = (["checkpoint"] if config.checkpoint is not None else []) + [key for key, _ in config.agent_options]
    key = rejected_keyword(err, given) if isinstance(err, TypeError) else None
    if key is not None:
        what = "checkpoint" if key == "checkpoint" and config.checkpoint is not None else f"option {key!r}"
        return f"{where(key)}: agent {config.agent!r} takes no {what} ({err})"
    if isinstance(err, TypeError):  # from inside the constructor: a bug there, not a refused keyword
        message = f"agent {config.agent!r} could not be built: TypeError: {err}"
    else:
        message = message_of(err)
    return f"{subject}: {message}" if subject else message


def harness_failure(summary: dict[str, Any]) -> str | None:
    """Why a run failed as a whole: every scene ended ``sim_error`` (None if any scene did not).

    ``sim_error`` is the harness's own failure (a worker that died on every attempt), never the
    agent's, so a run made only of them measured nothing and must not exit 0.
    """
    num = summary["num_scenes"]
    if not num or summary["outcomes"].get(SIM_ERROR, 0) != num:
        return None
    first = next(f for f in summary["failed"] if f["outcome"] == SIM_ERROR)
    return (
        f"every scene ({num} of {num}) ended {SIM_ERROR}, the evaluator's own failure, so nothing was scored; "
        f"first: {first['scene_id']}: {first['error']}"
    )
