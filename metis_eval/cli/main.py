"""Entry point of the ``metis-eval`` command.

Examples::

    metis-eval scenarios list --suite mini --format json
    metis-eval scenarios show mini-00003-cut_in --png cut_in.png
    metis-eval agents show metis
    metis-eval scenarios generate --suite navtest --num 50 --workers 2
    metis-eval train --preset tiny --suite navtrain --steps 3000 --out out/metis
    metis-eval ablation configs/ablation.toml --quick
    metis-eval replay runs/demo/recordings/mini-00003-cut_in.closed-loop.mcap --rescore --render cut_in.gif
"""

from __future__ import annotations

import os

import typer

from metis_eval.cli.lazy import LazyGroup

# The subcommands live in metis_eval.cli.lazy.COMMANDS and are imported only when one runs, so
# --help answers without importing any of them. Its help is click's plain text (rich_markup_mode
# None): typer's rich help would import rich for the one screen that must answer at once; each
# subcommand's own --help keeps rich's panels.
app = typer.Typer(
    name="metis-eval",
    cls=LazyGroup,
    help="NAVSIM-style closed-loop driving evaluation with the Metis world-action model.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


@app.callback()
def _root() -> None:
    """Make the app a group (typer runs an app with one command and no callback as that command)."""


@app.command()
def version() -> None:
    """Print the evaluator version."""
    from metis_eval import __version__  # read from the package metadata: only this command needs it

    typer.echo(__version__)


def main() -> None:
    """Run the CLI (the console script)."""
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # never "dummy": it renders blank frames
    app()
