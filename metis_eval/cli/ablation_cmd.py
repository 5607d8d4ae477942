"""``metis-eval ablation CONFIG.toml``: train every variant, score them, pair each with the default.

The harness is imported inside the command, so that ``metis-eval --help`` stays cheap.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.text import Text

from metis_eval.cli.errors import check_out_dir, console, fail, message_of
from metis_eval.cli.leaderboard_cmd import cell_progress


def ablation(
    config: Annotated[Path, typer.Argument(help="Ablation TOML (see configs/ablation.toml).")],
    quick: Annotated[bool, typer.Option(help="Apply the config's [quick] table: the pipeline at mini scale.")] = False,
    out: Annotated[Path | None, typer.Option(help="Output directory (default: the config's 'out').")] = None,
) -> None:
    """Train the variants (resumable), score them as a leaderboard, write ablation.{md,json}."""
    from metis_eval.ablation import AblationError, load_ablation, prepare, score_variants, train_variants
    from metis_eval.leaderboard import LeaderboardConfigError

    try:
        plan = load_ablation(config, quick=quick, out=out)
    except LeaderboardConfigError as err:
        fail(str(err))
    check_out_dir(plan.out, f"--out {plan.out}" if out is not None else f"{config}: out {plan.out}")
    try:
        prepare(plan, _echo)
        train_variants(plan, _echo)  # the generating and training processes write their own progress,
        with cell_progress() as progress:  # so the scoring bars start only once they are done
            score_variants(plan, progress)
    except AblationError as err:
        fail(str(err))
    except (ValueError, KeyError, OSError, RuntimeError) as err:
        fail(message_of(err))
    typer.echo((plan.out / "ablation.md").read_text())
    console().print(Text(f"wrote {plan.out / 'ablation.md'}, {plan.out / 'ablation.json'}, {plan.out / 'scores'}"))


def _echo(line: str) -> None:
    console().print(Text(line))  # as text: variant names and paths are data, not markup
