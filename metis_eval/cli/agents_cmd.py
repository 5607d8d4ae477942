"""``metis-eval agents``: the agents the evaluator can score, and the options each takes.

An agent's options are its constructor's keywords: types and defaults from its signature, help
from the ``Args:`` section of its docstring (``agents.registry.describe``), so what is listed is
what ``score -o KEY=VALUE`` accepts. The registry is imported inside the commands: reading the
Metis agent's signature imports torch, which ``metis-eval --help`` must not pay for.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated, Any

import typer

from metis_eval.cli.errors import FormatOption, fail, message_of, print_json
from metis_eval.cli.plain import columns
from metis_eval.text import printable

if TYPE_CHECKING:
    from agents.registry import AgentInfo

app = typer.Typer(help="List the agents and the options each takes (score -o KEY=VALUE).", no_args_is_help=True)


@app.command("list")
def list_(format: FormatOption = "table") -> None:
    """Every agent, with each option's type, default and help."""
    from agents.registry import agent_names

    _print([_describe(name) for name in agent_names()], format)


@app.command()
def show(
    name: Annotated[str, typer.Argument(help="An agent name (metis, pdm_closed, ...) or file.py:Class.")],
    format: FormatOption = "table",
) -> None:
    """One agent's options: type, default and help, from its constructor's signature and docstring."""
    _print([_describe(name)], format, one=True)


def _describe(name: str) -> AgentInfo:
    """The agent's summary and options; an unknown name or a file that cannot be loaded is a one-line error."""
    from agents.registry import describe_agent

    try:
        return describe_agent(name)
    except (KeyError, ValueError, OSError, ImportError, SyntaxError) as err:
        fail(message_of(err))


def _print(infos: list[AgentInfo], format: str, one: bool = False) -> None:
    """The agents as JSON (an object for ``show``, an array for ``list``) or as one table each."""
    if format == "json":
        data = [_as_json(info) for info in infos]
        print_json(data[0] if one else data)
        return
    typer.echo("\n\n".join(_table(info) for info in infos))


def _as_json(info: AgentInfo) -> dict[str, Any]:
    """An agent as JSON data; a default that JSON cannot hold is given as text."""
    from agents.registry import REQUIRED

    def default(value: Any) -> Any:
        try:
            json.dumps(value)
        except (TypeError, ValueError):
            return str(value)
        return value

    options = [
        {"name": o.name, "type": o.type, "required": o.default is REQUIRED, "help": o.help}
        | ({} if o.default is REQUIRED else {"default": default(o.default)})
        for o in info.options
    ]
    return {"name": info.name, "summary": info.summary, "options": options, "takes_other_options": info.open}


def _table(info: AgentInfo) -> str:
    """One agent: its name and summary, then its options' name, type, default and help."""
    from agents.registry import REQUIRED, shown

    title = f"{info.name}: {info.summary}" if info.summary else info.name
    if not info.options:
        return f"{printable(title)} (no options)"
    rows = [(o.name, o.type, "(required)" if o.default is REQUIRED else shown(o.default), o.help) for o in info.options]
    table = columns(("option", "type", "default", "help"), rows, title=title)
    return f"{table}\n(also passes on options it does not list)" if info.open else table
