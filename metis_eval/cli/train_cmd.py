"""``metis-eval train``: build training data from a suite, train the codec, then the Metis MoT."""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.text import Text

from metis_eval.cli.errors import console, fail, message_of, one_of
from metis_eval.cli.scenarios_cmd import _load


def train(
    ctx: typer.Context,
    preset: Annotated[str, typer.Option(help="Model preset: tiny (CPU) or paper (6B).")] = "tiny",
    suite: Annotated[
        str, typer.Option(help="Training suite (generate it first with `scenarios generate`).")
    ] = "navtrain",
    mask: Annotated[str, typer.Option(help="Attention mask: asymmetric, joint or isolated.")] = "asymmetric",
    steps: Annotated[int, typer.Option(min=1, help="MoT optimiser steps.")] = 3000,
    out: Annotated[Path | None, typer.Option(help="Checkpoint directory (default out/metis-<preset>-<mask>).")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from <out>/train_state if it exists.")] = False,
    num_scenes: Annotated[int | None, typer.Option(min=1, help="Use only the first scenes of the suite.")] = None,
    root: Annotated[Path | None, typer.Option(help="Root directory holding generated suites.")] = None,
    batch_size: Annotated[int, typer.Option(min=1)] = 32,
    lr: Annotated[float, typer.Option(help="Peak AdamW learning rate.")] = 3e-4,
    codec_steps: Annotated[int, typer.Option(min=0, help="Codec steps, trained first and then frozen.")] = 1500,
    video_loss_weight: Annotated[float, typer.Option(help="lambda in L = L_action + lambda L_video.")] = 1.0,
    save_every: Annotated[int, typer.Option(min=0, help="Save resumable state every N steps (0: end only).")] = 500,
    seed: Annotated[int, typer.Option(help="Seeds initialisation, batches and noise.")] = 0,
    workers: Annotated[int, typer.Option(min=1, help="Processes rendering training clips.")] = 1,
    threads: Annotated[int | None, typer.Option(min=1, help="torch CPU threads.")] = None,
    cache_dir: Annotated[Path, typer.Option(help="Where built training data is cached.")] = Path("generated/training"),
) -> None:
    """Train a Metis checkpoint (safetensors + JSON) on a scenario suite."""
    import torch

    from agents.metis.config import MASKS
    from agents.metis.config import preset as get_preset
    from agents.metis.train import TrainOptions
    from agents.metis.train import train as run_training
    from metis_eval.training.data import DataSpec

    if mask not in MASKS:
        fail(f"--mask {mask}: expected {one_of(MASKS)}")
    try:
        config = get_preset(preset, mask=mask, video_loss_weight=video_loss_weight)
    except KeyError as err:
        fail(f"--preset {preset}: {message_of(err)}")
    except ValueError as err:
        fail(f"--mask {mask}: {err}")
    if threads:
        torch.set_num_threads(threads)
    options = TrainOptions(
        steps=steps, batch_size=batch_size, lr=lr, codec_steps=codec_steps, save_every=save_every, seed=seed
    )
    out = out or Path("out") / f"metis-{preset}-{mask}"
    spec = DataSpec(image_height=config.image_height, image_width=config.image_width, seed=seed)
    data, key = _training_data(suite, root, spec, cache_dir, num_scenes, workers)
    metadata = {
        "suite": suite,
        "data_key": key,
        "data_spec": {k: str(v) for k, v in dataclasses.asdict(spec).items()},
        "command": _command_line(ctx),
    }
    with _bar() as bar:
        on_progress = _progress_reporter(bar)
        policy = run_training(data, config, options, out, resume=resume, on_progress=on_progress, metadata=metadata)
    _print_saved(out, policy.metadata)


def _print_saved(out: Path, meta: dict) -> None:
    """The final line: where the checkpoint went and its losses (the path printed as text, not markup)."""
    losses = (
        f"loss {meta['final_loss']:.4f} (action {meta['final_action_loss']:.4f}, video {meta['final_video_loss']:.4f})"
    )
    console.print(Text.assemble(("saved", "green"), f" {out} in {meta['wall_time_s']:.0f} s: {losses}"))


def _progress_reporter(bar: Progress):
    """A training progress callback: one bar per phase, plain lines when stderr is a log file."""
    tasks = {}

    def on_progress(phase: str, step: int, total: int, metrics: dict[str, float]) -> None:
        if phase not in tasks:
            tasks[phase] = bar.add_task(f"training {phase}", total=total, info="")
        if step % 10 == 0 or step == total:
            info = " ".join(f"{k} {v:.4f}" for k, v in metrics.items())
            bar.update(tasks[phase], completed=step, info=info)
            if not console.is_terminal and (step % 100 == 0 or step == total):
                console.print(f"{phase} step {step}/{total}: {info}")  # a log file gets plain lines

    return on_progress


def _command_line(ctx: typer.Context) -> str:
    """The command as typed (the options given on the command line), from the CLI's context.

    Not ``sys.argv``: under a test runner or ``python -m`` that is someone else's command line.
    """
    parts = ["metis-eval", ctx.info_name or "train"]
    for param in ctx.command.params:
        source = ctx.get_parameter_source(param.name)
        if source is None or source.name != "COMMANDLINE":
            continue
        value = ctx.params[param.name]
        if isinstance(value, bool):
            parts.append(param.opts[0] if value else param.secondary_opts[0])
        else:
            parts += [param.opts[0], str(value)]
    return shlex.join(parts)


def _training_data(suite: str, root, spec, cache_dir, num_scenes, workers: int):
    """Build (or load from the cache) the training clips for a ``DataSpec``, with a progress bar."""
    from metis_eval.training.data import load_or_build

    loaded = _load(suite, root)
    count = min(num_scenes or len(loaded.scene_ids), len(loaded.scene_ids))
    with _bar() as bar:
        task = bar.add_task(escape(f"rendering {suite} clips"), total=count, info="")
        data, key = load_or_build(
            loaded, spec, cache_dir, num_scenes=num_scenes, workers=workers, on_scene=lambda _: bar.advance(task)
        )
        bar.update(task, completed=count)
    console.print(Text(f"{len(data)} samples from {count} scenes (cache key {key})"))
    return data, key


def _bar() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
        console=console,
    )
