"""``metis-eval train``: build training data from a suite, train the codec, then the Metis MoT.

The same command runs under ``torchrun --nproc-per-node N`` (one node or many): every rank runs
it, rank 0 renders the training clips first (the others then read its cache), and only rank 0
shows progress and writes the checkpoint (see :mod:`agents.metis.distributed`).
"""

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

ImageSizeOption = Annotated[
    int | None, typer.Option(min=16, help="Model input height and width in px (default: the preset's).")
]
ActionDimOption = Annotated[
    int | None, typer.Option(min=8, help="Action-expert width; its FFN is 4x (default: the preset's).")
]


def train(
    ctx: typer.Context,
    preset: Annotated[str, typer.Option(help="Model preset: tiny (CPU) or paper (6B).")] = "tiny",
    suite: Annotated[
        list[str],
        typer.Option(
            help="Training suite (generate it first with `scenarios generate`), or SUITE:N for its first N "
            "scenes; repeat it for a mixture (--suite navtrain:1000 --suite town-train:200)."
        ),
    ] = ["navtrain"],  # noqa: B006 (typer's list default; never mutated)
    mask: Annotated[str, typer.Option(help="Attention mask: asymmetric, joint or isolated.")] = "asymmetric",
    steps: Annotated[int, typer.Option(min=1, help="MoT optimiser steps.")] = 3000,
    out: Annotated[Path | None, typer.Option(help="Checkpoint directory (default out/metis-<preset>-<mask>).")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from <out>/train_state if it exists.")] = False,
    num_scenes: Annotated[
        int | None, typer.Option(min=1, help="Use only the first scenes of each suite given without :N.")
    ] = None,
    root: Annotated[Path | None, typer.Option(help="Root directory holding generated suites.")] = None,
    batch_size: Annotated[int, typer.Option(min=1)] = 32,
    lr: Annotated[float, typer.Option(help="Peak AdamW learning rate.")] = 3e-4,
    codec_steps: Annotated[int, typer.Option(min=0, help="Codec steps, trained first and then frozen.")] = 1500,
    video_loss_weight: Annotated[float, typer.Option(help="lambda in L = L_action + lambda L_video.")] = 1.0,
    image_size: ImageSizeOption = None,
    action_dim: ActionDimOption = None,
    save_every: Annotated[int, typer.Option(min=0, help="Save resumable state every N steps (0: end only).")] = 500,
    seed: Annotated[int, typer.Option(help="Seeds initialisation, batches and noise.")] = 0,
    workers: Annotated[int, typer.Option(min=1, help="Processes rendering training clips.")] = 1,
    threads: Annotated[int | None, typer.Option(min=1, help="torch CPU threads.")] = None,
    cache_dir: Annotated[Path, typer.Option(help="Where built training data is cached.")] = Path("generated/training"),
    grad_accum: Annotated[
        int, typer.Option(min=1, help="Micro-batches per step; global batch = batch-size x this x ranks.")
    ] = 1,
    clip_norm: Annotated[float, typer.Option(min=0.0, help="Global gradient-norm clip (0: none).")] = 1.0,
    device: Annotated[str, typer.Option(help="auto, cpu, cuda or cuda:N (torchrun: the LOCAL_RANK GPU).")] = "auto",
    dtype: Annotated[str, typer.Option(help="Autocast dtype: auto, float32, bfloat16 or float16.")] = "auto",
    sharding: Annotated[
        str, typer.Option(help="Under torchrun: auto (fsdp for paper, ddp otherwise), ddp or fsdp.")
    ] = "auto",
    activation_checkpointing: Annotated[
        str, typer.Option(help="Recompute MoT layers in backward: auto (on for paper), on or off.")
    ] = "auto",
    loader_workers: Annotated[int, typer.Option(min=0, help="DataLoader processes preparing batches.")] = 0,
    recovery_starts: Annotated[
        int, typer.Option(min=0, help="Perturbed recovery starts per logged start in the training data.")
    ] = 1,
    recovery_lateral: Annotated[
        float | None, typer.Option(min=0.0, help="Largest sideways shift of a recovery start in m (default 1.2).")
    ] = None,
    recovery_heading: Annotated[
        float | None, typer.Option(min=0.0, help="Largest heading change of a recovery start in rad (default 0.12).")
    ] = None,
) -> None:
    """Train a Metis checkpoint (safetensors + JSON) on a scenario suite."""
    import torch

    from agents.metis import distributed
    from agents.metis.train import TrainOptions, make_runtime
    from metis_eval.walking.run import is_walking_suite

    sources = _sources(suite, num_scenes)
    tasks = {"walk" if is_walking_suite(s.suite) else "drive" for s in sources}  # the suite knows its task
    if len(tasks) > 1:
        fail(f"--suite {' --suite '.join(suite)}: a mixture must be all driving or all walking suites")
    config = _config(preset, mask, video_loss_weight, image_size, action_dim, tasks.pop())
    if threads:
        torch.set_num_threads(threads)
    try:
        options = TrainOptions(
            **dict(steps=steps, batch_size=batch_size, lr=lr, codec_steps=codec_steps, save_every=save_every),
            **dict(seed=seed, grad_accum=grad_accum, grad_clip=clip_norm, device=device, dtype=dtype),
            **dict(sharding=sharding, activation_checkpointing=activation_checkpointing, loader_workers=loader_workers),
        )
        runtime = make_runtime(options, config)  # joins the process group under torchrun
    except ValueError as err:
        fail(str(err))
    try:
        # Unset bounds keep DataSpec's defaults, so the data key (and the cache) of older runs holds.
        bounds = dict(lateral_m=recovery_lateral, heading_rad=recovery_heading)
        recovery = dict(perturbed=recovery_starts, **{k: v for k, v in bounds.items() if v is not None})
        data_args = (sources, root, cache_dir, workers, recovery)
        _train_in_job(ctx, data_args, config, options, out, resume, runtime)
    finally:
        distributed.shutdown(runtime.env)


def _sources(suites: list[str], num_scenes: int | None):
    """The training mixture's sources from ``--suite`` values, or a CLI error naming the bad one."""
    from metis_eval.training.data import Source

    try:
        sources = [Source.parse(text, num_scenes) for text in suites]
    except ValueError as err:
        fail(f"--suite {err}")
    names = [s.suite for s in sources]
    if len(set(names)) < len(names):
        fail(f"--suite {' --suite '.join(suites)}: a suite is given twice; give each once, with :N for its scenes")
    return sources


def _config(
    preset: str,
    mask: str,
    video_loss_weight: float,
    image_size: int | None,
    action_dim: int | None,
    task: str = "drive",
):
    """The preset's configuration with the CLI's overrides, or a clear CLI error naming the flag."""
    from agents.metis.config import MASKS, training_config

    if mask not in MASKS:
        fail(f"--mask {mask}: expected {one_of(MASKS)}")
    try:
        return training_config(
            preset,
            mask=mask,
            video_loss_weight=video_loss_weight,
            image_size=image_size,
            action_dim=action_dim,
            task=task,
        )
    except KeyError as err:
        fail(f"--preset {preset}: {message_of(err)}")
    except ValueError as err:
        fail(f"{_flag_of(err)}: {err}")


def _flag_of(err: ValueError) -> str:
    """The CLI flag behind a config error (``MetisConfig.image_height: ...`` -> ``--image-size``)."""
    text = str(err)
    for field, flag in (("image_", "--image-size"), ("action_", "--action-dim"), ("mask", "--mask")):
        if f"MetisConfig.{field}" in text:
            return flag
    return "--preset"


def _train_in_job(ctx, data_args, config, options, out, resume, runtime) -> None:
    """Data (rank 0 first), training, and the final line (rank 0 only).

    ``data_args`` is (sources, root, cache_dir, workers, recovery): the mixture's
    :class:`~metis_eval.training.data.Source` list, and last the recovery starts' ``DataSpec``
    fields.
    """
    from agents.metis.train import train as run_training
    from metis_eval.training.data import LATERAL_ACCELERATION, DataSpec
    from metis_eval.training.walk_data import WalkDataSpec

    preset, mask, main = config.preset, config.mask, runtime.env.is_main
    walk = "-walk" if config.task == "walk" else ""
    out = out or Path("out") / f"metis-{preset}-{mask}{walk}"
    sources, root, cache_dir, workers, recovery = data_args
    size = dict(image_height=config.image_height, image_width=config.image_width)
    # walking samples have no recovery starts: the waypoints are positions, not a lane to rejoin
    spec = WalkDataSpec(**size) if walk else DataSpec(**size, **recovery, seed=options.seed)
    data, key, counts = _job_training_data(runtime.env, sources, root, spec, cache_dir, workers)
    metadata = {
        # one suite is named as it always was; a mixture as suite:N+suite:N, each source below
        "suite": sources[0].suite if len(sources) == 1 else "+".join(s.label for s in sources),
        "data_key": key,
        "data_spec": {k: str(v) for k, v in dataclasses.asdict(spec).items()},
        "command": _command_line(ctx),
    }
    if len(sources) > 1:
        metadata["sources"] = counts
    if not walk:  # how the ego status was built, so the agent reads the same (MetisAgent's lateral_acceleration)
        metadata["lateral_acceleration"] = LATERAL_ACCELERATION
    with _bar(main) as bar:
        on_progress = _progress_reporter(bar) if main else None
        try:
            policy = run_training(data, config, options, out, resume=resume, on_progress=on_progress, metadata=metadata)
        except ValueError as err:
            fail(str(err))
    if main:
        _print_saved(out, policy.metadata)


def _job_training_data(env, sources, root, spec, cache_dir, workers):
    """The training data on every rank: rank 0 renders and caches it, then each node's first rank, then the rest.

    The order keeps ranks from rendering the same clips and racing to write the same cache
    directory (on a shared file system only rank 0 renders; elsewhere one rank per node does).
    """
    from agents.metis import distributed

    result = None
    for turn in (env.rank == 0, env.rank != 0 and env.local_rank == 0, env.local_rank != 0):
        if turn:
            result = _mixture_data(sources, root, spec, cache_dir, workers, quiet=not env.is_main)
        distributed.barrier(env)
    return result


def _print_saved(out: Path, meta: dict) -> None:
    """The final line: where the checkpoint went and its losses (the path printed as text, not markup)."""
    losses = (
        f"loss {meta['final_loss']:.4f} (action {meta['final_action_loss']:.4f}, video {meta['final_video_loss']:.4f})"
    )
    console().print(Text.assemble(("saved", "green"), f" {out} in {meta['wall_time_s']:.0f} s: {losses}"))


def _progress_reporter(bar: Progress):
    """A training progress callback: one bar per phase, plain lines when stderr is a log file."""
    tasks = {}

    def on_progress(phase: str, step: int, total: int, metrics: dict[str, float]) -> None:
        if phase not in tasks:
            tasks[phase] = bar.add_task(f"training {phase}", total=total, info="")
        if step % 10 == 0 or step == total:
            info = " ".join(f"{k} {v:.4f}" for k, v in metrics.items())
            bar.update(tasks[phase], completed=step, info=info)
            if not console().is_terminal and (step % 100 == 0 or step == total):
                console().print(f"{phase} step {step}/{total}: {info}")  # a log file gets plain lines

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
        elif isinstance(value, list | tuple):
            parts += [item for v in value for item in (param.opts[0], str(v))]
        else:
            parts += [param.opts[0], str(value)]
    return shlex.join(parts)


def _mixture_data(sources, root, spec, cache_dir, workers: int, quiet: bool = False):
    """(data, key, per-source counts) of a mixture: each source built (or loaded) and cached alone."""
    import numpy as np

    from metis_eval.training.data import concatenate, mixture_key

    parts, keys, counts = [], [], []
    for source in sources:
        data, key = _training_data(source.suite, root, spec, cache_dir, source.num_scenes, workers, quiet)
        parts.append(data)
        keys.append(key)
        scenes = len(np.unique(data.scene_ids))
        counts.append({"suite": source.suite, "num_scenes": scenes, "data_key": key, "num_samples": len(data)})
    return concatenate(parts), mixture_key(keys), counts


def _training_data(suite: str, root, spec, cache_dir, num_scenes, workers: int, quiet: bool = False):
    """Build (or load from the cache) the training clips for a ``DataSpec``, with a progress bar."""
    from metis_eval.training.data import load_or_build

    loaded = _load(suite, root)
    count = min(num_scenes or len(loaded.scene_ids), len(loaded.scene_ids))
    with _bar(not quiet) as bar:
        task = bar.add_task(escape(f"rendering {suite} clips"), total=count, info="")
        data, key = load_or_build(
            loaded,
            spec,
            cache_dir,
            num_scenes=num_scenes,
            workers=workers,
            on_scene=lambda _: bar.advance(task),
        )
        bar.update(task, completed=count)
    if not quiet:
        console().print(Text(f"{len(data)} samples from {count} scenes (cache key {key})"))
    return data, key


def _bar(show: bool = True) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
        console=console(),
        disable=not show,  # other ranks of a torchrun job stay quiet
    )
