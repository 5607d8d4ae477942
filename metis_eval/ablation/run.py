"""Run an ablation: train every variant (resumable), score them all as one leaderboard, pair each with the default.

Every step can be interrupted and continued by running the same command again: a finished
checkpoint is kept (and checked against the config, never silently overwritten), an unfinished
one resumes from its saved training state, and scoring resumes through the run store.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from metis_eval.ablation.config import Ablation, Row, Variant
from metis_eval.leaderboard.config import Entry, Leaderboard
from metis_eval.leaderboard.run import CellProgress, run_leaderboard
from metis_eval.runs.config import Execution
from metis_eval.runs.store import ResultStore
from metis_eval.runs.summary import paired_difference

Echo = Callable[[str], None]


class AblationError(RuntimeError):
    """A step of the ablation that cannot go on (a training run that failed, a stale checkpoint)."""


def _cli(*args: str) -> list[str]:
    """A ``metis-eval`` command line run with this interpreter (the venv's, whatever PATH says)."""
    return [sys.executable, "-m", "metis_eval", *args]


def _args(command: list[str]) -> list[str]:
    """The ``metis-eval`` arguments of a :func:`_cli` command line (what follows ``python -m metis_eval``)."""
    return command[3:]


def shown(command: list[str]) -> str:
    """A command as a user would type it (``metis-eval ...``, not ``python -m metis_eval ...``)."""
    return shlex.join(["metis-eval", *_args(command)])


def ensure_suite(suite: str, num_scenes: int | None, root: str | None, workers: int, echo: Echo) -> None:
    """Generate ``suite`` (``num_scenes`` of it, or its default size) unless that many scenes exist."""
    from scenarios import suites

    try:
        have = len(suites.load_suite(suite, root).scene_ids)
    except FileNotFoundError:
        have = 0
    need = num_scenes or suites.suite_spec(suite).num_scenes
    if have >= need:
        return
    echo(f"generating {suite} ({need} scenes; {have} found)")
    command = _cli("scenarios", "generate", "--suite", suite, "--num", str(need), "--workers", str(workers))
    _call(command + (["--out", root] if root else []), f"generating {suite}")


def _call(command: list[str], what: str, isolate: bool = True) -> None:
    """Run a ``metis-eval`` command line (from :func:`_cli`) in a process of its own, or in this one."""
    code = subprocess.run(command, check=False).returncode if isolate else _in_process(command)
    if code != 0:
        raise AblationError(f"{what} failed (exit {code}): {' '.join(command)}")


def _in_process(command: list[str]) -> int:
    """The exit status of a ``metis-eval`` command line run in this process, as the CLI would run it."""
    import click

    from metis_eval.cli.main import app

    try:
        code = app(_args(command), prog_name="metis-eval", standalone_mode=False)
    except click.ClickException as err:  # a usage error: shown as the CLI shows it
        err.show()
        return err.exit_code
    return code if isinstance(code, int) else 0


def train_command(ablation: Ablation, variant: Variant) -> list[str]:
    """The ``metis-eval train`` command of one variant (with ``--resume``: reruns continue it)."""
    budget = ablation.train
    command = _cli("train", "--preset", "tiny", "--suite", budget.suite, *variant.train_flags())
    command += ["--steps", str(budget.steps), "--codec-steps", str(budget.codec_steps)]
    command += ["--batch-size", str(budget.batch_size), "--seed", str(budget.seed), "--workers", str(budget.workers)]
    command += ["--save-every", str(budget.save_every), "--cache-dir", str(ablation.cache_dir())]
    command += ["--num-scenes", str(budget.num_scenes)] if budget.num_scenes else []
    command += ["--threads", str(budget.threads)] if budget.threads else []
    command += ["--root", ablation.root] if ablation.root else []
    return command + ["--resume", "--out", str(ablation.checkpoint_dir(variant))]


def _expected(ablation: Ablation, variant: Variant) -> dict[str, Any]:
    """What a finished checkpoint of ``variant`` must record (model fields and training options)."""
    from agents.metis.config import training_config

    model = training_config(
        "tiny",
        mask=variant.mask,
        video_loss_weight=variant.video_loss_weight,
        image_size=variant.image_size,
        action_dim=variant.action_dim,
    ).to_dict()
    budget = ablation.train
    options = {"steps": budget.steps, "codec_steps": budget.codec_steps, "batch_size": budget.batch_size}
    return {"model": model, "options": options | {"seed": budget.seed}, "suite": budget.suite}


def finished(ablation: Ablation, variant: Variant) -> bool:
    """Whether the variant's checkpoint exists and was trained as the config says.

    Raises:
        AblationError: A finished checkpoint in the variant's folder that was trained otherwise
            (another budget, architecture or suite): it is never overwritten.
    """
    from agents.metis.checkpoint import CheckpointError, read_config

    directory = ablation.checkpoint_dir(variant)
    if not (directory / "config.json").is_file():
        return False
    try:
        document = read_config(directory)
    except CheckpointError as err:
        raise AblationError(f"{directory}: {err}") from err
    want, training = _expected(ablation, variant), document.get("training", {})
    found = {"model": document["model"], "options": training.get("options", {}), "suite": training.get("suite")}
    stale = [f"model.{k}" for k, v in want["model"].items() if found["model"].get(k) != v]
    stale += [f"options.{k}" for k, v in want["options"].items() if found["options"].get(k) != v]
    stale += ["suite"] if found["suite"] != want["suite"] else []
    if stale:
        raise AblationError(
            f"{directory}: a checkpoint trained otherwise than {ablation.source} says for {variant.name!r} "
            f"(differs in {', '.join(stale)}); move it away or change the ablation's out"
        )
    return True


def prepare(ablation: Ablation, echo: Echo) -> None:
    """Generate the training and scoring suites that are missing (or too small)."""
    ensure_suite(ablation.train.suite, ablation.train.num_scenes, ablation.root, ablation.train.workers, echo)
    for suite in ablation.score.suites:
        ensure_suite(suite, ablation.score.num_scenes, ablation.root, ablation.score.workers, echo)


def train_variants(ablation: Ablation, echo: Echo) -> None:
    """Train every variant that has no finished checkpoint (resuming any saved state)."""
    for variant in ablation.variants:
        if finished(ablation, variant):
            echo(f"trained: {variant.name} ({ablation.checkpoint_dir(variant)})")
            continue
        command = train_command(ablation, variant)
        echo(f"training {variant.name}: {shown(command)}")
        _call(command, f"training {variant.name!r}", ablation.train.isolate)
        finished(ablation, variant)  # the new checkpoint must match what was asked


def entries(ablation: Ablation) -> tuple[Entry, ...]:
    """The leaderboard entry of every row of the ablation's table."""
    return tuple(_entry(ablation, row) for row in ablation.rows())


def _entry(ablation: Ablation, row: Row) -> Entry:
    # The factors are compared on the plain sampler (one sample, no ensembling), as the paper
    # compares them. A joint-mask model's actions attend the future video, so it needs the video.
    options = {"steps": row.steps, "num_samples": 1, "consistency": 0.0}
    options |= {"with_video": True} if row.variant.mask == "joint" else {}
    note = f"{row.variant.name}: {', '.join(row.variant.changes(ablation.default)) or 'the default'}"
    return Entry(row.name, "metis", str(ablation.checkpoint_dir(row.variant)), tuple(sorted(options.items())), note)


def leaderboard(ablation: Ablation) -> Leaderboard:
    """The scoring of every entry as a leaderboard under ``out/scores``."""
    score = ablation.score
    execution = Execution(score.workers, score.batch_size, threads=score.threads, isolate=score.isolate)
    return Leaderboard(
        name=ablation.name,
        out=ablation.out / "scores",
        suites=score.suites,
        modes=score.modes,
        traffic=None,
        protocol=None,
        lqr="navsim",
        num_scenes=score.num_scenes,
        root=ablation.root,
        record=False,
        entries=entries(ablation),
        execution=execution,
    )


def scene_epdms(run_dir: Path, config_hash: str) -> dict[str, float]:
    """Scene id -> EPDMS of one run in ``run_dir`` (a scene that did not score counts 0)."""
    with ResultStore(run_dir) as store:
        return store.epdms_by_scene(config_hash)


def paired(board: Leaderboard, cells: list[dict[str, Any]], default: str) -> list[dict[str, Any]]:
    """Every cell's paired difference from the default entry's cell of the same suite and mode."""
    scores = {
        (c["entry"], c["suite"], c["mode"]): scene_epdms(board.entry_dir(c["entry"]), c["config_hash"]) for c in cells
    }
    out = []
    for cell in cells:
        base = scores[(default, cell["suite"], cell["mode"])]
        mine = scores[(cell["entry"], cell["suite"], cell["mode"])]
        difference = paired_difference(mine, base, expected=cell["summary"]["num_scenes"])
        out.append({"entry": cell["entry"], "suite": cell["suite"], "mode": cell["mode"], **difference})
    return out


def score_variants(ablation: Ablation, progress: CellProgress | None = None) -> dict[str, Any]:
    """Score the trained variants, pair each with the default; writes ``out/ablation.{json,md}``."""
    from metis_eval.ablation.report import write_tables

    board = leaderboard(ablation)
    cells, _ = run_leaderboard(board, progress)
    differences = paired(board, cells, ablation.default.name)
    trained = {v.name: _training_record(ablation, v) for v in ablation.variants}
    return write_tables(ablation, cells, differences, trained)


def run_ablation(ablation: Ablation, echo: Echo = print, progress: CellProgress | None = None) -> dict[str, Any]:
    """Generate what is missing, train every variant, score and compare them; returns the JSON data."""
    prepare(ablation, echo)
    train_variants(ablation, echo)
    return score_variants(ablation, progress)


def _training_record(ablation: Ablation, variant: Variant) -> dict[str, Any]:
    """The variant's command and what its checkpoint says about its training (time, losses)."""
    from agents.metis.checkpoint import read_config

    directory = ablation.checkpoint_dir(variant)
    training = read_config(directory).get("training", {})
    keys = ("wall_time_s", "final_action_loss", "final_video_loss", "codec_loss", "num_samples", "samples_per_s")
    return {"checkpoint": str(directory), "command": shown(train_command(ablation, variant))} | {
        k: training.get(k) for k in keys
    }
