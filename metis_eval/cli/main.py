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

from metis_eval import __version__
from metis_eval.cli import (
    ablation_cmd,
    agents_cmd,
    leaderboard_cmd,
    replay_cmd,
    report_cmd,
    scenarios_cmd,
    score_cmd,
    train_cmd,
)

app = typer.Typer(
    name="metis-eval",
    help="NAVSIM-style closed-loop driving evaluation with the Metis world-action model.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(scenarios_cmd.app, name="scenarios")
app.add_typer(agents_cmd.app, name="agents")
app.command("train")(train_cmd.train)
app.command("score")(score_cmd.score)
app.command("verify")(score_cmd.verify)
app.command("replay")(replay_cmd.replay)
app.command("leaderboard")(leaderboard_cmd.leaderboard)
app.command("report")(report_cmd.report)
app.command("ablation")(ablation_cmd.ablation)


@app.command()
def version() -> None:
    """Print the evaluator version."""
    typer.echo(__version__)


def main() -> None:
    """Run the CLI (the console script)."""
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")  # never "dummy": it renders blank frames
    app()
