"""Training: the codec first, then the MoT with the joint flow-matching loss.

Everything is a pure function of the data, the options and the seed: step ``k`` draws its batch
and its noise from generators seeded with ``(seed, k)``, and the learning rate is a function of
``k``. A run resumed from its last saved state therefore ends with exactly the weights of an
uninterrupted run (tested). The training state (optimizer moments, step, loss history) is kept
in ``<out>/train_state/`` as safetensors plus JSON, like the checkpoint itself.

At scale (``torchrun``, see :mod:`agents.metis.distributed`) the same holds per global batch:
step ``k`` draws one global batch of ``batch_size * grad_accum * world_size`` samples and its
noise, rank ``r`` takes the ``r``-th contiguous shard of it and splits that into ``grad_accum``
micro-batches, so the samples and noise each step trains on do not depend on how they are spread
over processes (only the order of the floating-point sums does).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.torch
import torch
from torch import nn

from agents.metis import distributed as dist_util
from agents.metis.checkpoint import save_checkpoint
from agents.metis.config import MetisConfig
from agents.metis.device import autocast, resolve_device, resolve_dtype
from agents.metis.distributed import DistEnv
from agents.metis.flow import Losses, flow_matching_loss, interpolate, joint_loss, sample_flow_time
from agents.metis.model import MetisModel
from agents.metis.normalization import (
    NUM_COMMANDS,
    ego_vector,
    fit_stats,
    frames_to_tensor,
    normalize_actions,
    normalize_latents,
    walk_vector,
)
from agents.metis.policy import MetisPolicy
from scenarios.scenario import instruction_for

STATE_DIR = "train_state"
WALK_INSTRUCTION = "walk to the target"
"""The one instruction of every walking sample (the target itself is in the ego token)."""
Progress = Callable[[str, int, int, dict[str, float]], None]
"""``on_progress(phase, step, total, metrics)``: phase is ``codec`` or ``model``."""


@dataclasses.dataclass(frozen=True)
class TrainingData:
    """Training samples built from scenario logs (``metis_eval.training`` builds them).

    Attributes:
        frames: (N, 1 + F, H, W, 3) uint8 clips: the current front frame, then the frames at the
            8 future plan times, at the model's resolution.
        poses: (N, 8, 3) float64 target poses (x m, y m, heading rad) in the ego frame at the start.
        velocity: (N, 2) ego-frame velocity in m/s at the start.
        acceleration: (N, 2) ego-frame acceleration in m/s^2.
        command: (N,) int64 driving commands.
        scene_ids: (N,) the scene each sample comes from.
        target: (N, 2) float64 metres, the walking target in the walker's frame; None for driving.
            A walking set's ``poses`` are (N, 5, 2) waypoints 1 s apart, its ``acceleration``
            zeros and its ``command`` zeros (a walker has no route command).
    """

    frames: np.ndarray
    poses: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    command: np.ndarray
    scene_ids: np.ndarray
    target: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def validate(self, config: MetisConfig, source: str = "training data") -> None:
        """Check shapes and dtypes against ``config``.

        Raises:
            ValueError: Naming ``source``, the field, the expected and the found shape.
        """
        n = len(self)
        clip = (n, 1 + config.num_future_frames, config.image_height, config.image_width, 3)
        expected = {
            "frames": (clip, np.uint8),
            "poses": ((n, config.num_waypoints, config.action_channels), None),
            "velocity": ((n, 2), None),
            "acceleration": ((n, 2), None),
            "command": ((n,), None),
            "scene_ids": ((n,), None),
        }
        if config.task == "walk":
            expected["target"] = ((n, 2), None)
        elif self.target is not None:
            raise ValueError(f"{source}: target: a driving model trains without walking targets")
        for name, (shape, dtype) in expected.items():
            value = getattr(self, name)
            if value is None:
                raise ValueError(f"{source}: {name}: expected shape {shape} for task {config.task!r}, found nothing")
            if value.shape != shape or (dtype is not None and value.dtype != dtype):
                raise ValueError(f"{source}: {name}: expected shape {shape}, found {value.shape} {value.dtype}")
        if n == 0:
            raise ValueError(f"{source}: expected at least one sample, found none")
        if np.any((self.command < 0) | (self.command >= NUM_COMMANDS)):
            raise ValueError(f"{source}: command: expected values in 0..{NUM_COMMANDS - 1}")


@dataclasses.dataclass(frozen=True)
class TrainOptions:
    """Optimisation settings.

    Attributes:
        steps: MoT optimiser steps.
        batch_size: Samples per micro-batch on each rank. The global batch of one optimiser
            step is ``batch_size * grad_accum * world_size`` samples.
        lr: Peak AdamW learning rate.
        weight_decay: AdamW weight decay (the paper's 0.01).
        warmup_steps: Linear warm-up before the cosine decay.
        min_lr_ratio: The cosine decays to ``lr * min_lr_ratio``.
        grad_clip: Global gradient-norm clip over all ranks' gradients (``--clip-norm``; 0: none).
        codec_steps: Codec optimiser steps (run first; the codec is then frozen).
        codec_batch_size: Clips per codec step.
        codec_lr: Codec learning rate.
        save_every: Save the training state every this many MoT steps (0: only at the end).
        seed: Seeds the initialisation, every batch and every noise draw.
        grad_accum: Micro-batches accumulated per optimiser step on each rank.
        device: ``auto``, ``cpu``, ``cuda``, ``cuda:1``, ... (under torchrun CUDA ranks take the
            GPU of their ``LOCAL_RANK``).
        dtype: Autocast dtype of the MoT forward: ``auto``, ``float32``, ``bfloat16`` or
            ``float16`` (weights, optimizer state and the loss stay float32).
        sharding: ``auto`` (FSDP for ``paper``, DDP otherwise), ``ddp`` or ``fsdp``; used only
            with more than one process.
        activation_checkpointing: ``auto`` (on for ``paper``), ``on`` or ``off``: recompute each
            MoT layer in the backward pass instead of keeping its activations.
        loader_workers: DataLoader worker processes preparing batches (0: the training process).
    """

    steps: int = 3000
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 0.01
    warmup_steps: int = 100
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    codec_steps: int = 1500
    codec_batch_size: int = 8
    codec_lr: float = 1e-3
    save_every: int = 500
    seed: int = 0
    grad_accum: int = 1
    device: str = "auto"
    dtype: str = "auto"
    sharding: str = "auto"
    activation_checkpointing: str = "auto"
    loader_workers: int = 0

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "codec_batch_size", "grad_accum"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainOptions.{name}: expected at least 1, found {getattr(self, name)}")
        if self.codec_steps < 0 or self.save_every < 0:
            raise ValueError("TrainOptions.codec_steps and save_every: expected non-negative values")
        if self.loader_workers < 0:
            raise ValueError(f"TrainOptions.loader_workers: expected at least 0, found {self.loader_workers}")
        dist_util.resolve_sharding(self.sharding, "tiny")  # raises on an unknown value
        dist_util.resolve_checkpointing(self.activation_checkpointing, "tiny")


def learning_rate(step: int, total: int, peak: float, warmup: int, min_ratio: float) -> float:
    """Linear warm-up to ``peak``, then cosine decay to ``peak * min_ratio`` at ``total``."""
    if step < warmup:
        return peak * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return peak * (min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress)))


def _generator(seed: int, phase: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed((seed * 1_000_003 + phase) * 10_000_019 + step)


def _batch(seed: int, phase: int, step: int, n: int, size: int) -> np.ndarray:
    return np.random.default_rng([seed, phase, step]).choice(n, size=min(size, n), replace=False)


# ---- the codec --------------------------------------------------------------------------


def train_codec(
    policy: MetisPolicy,
    data: TrainingData,
    options: TrainOptions,
    on_progress: Progress | None = None,
    device: torch.device | None = None,
) -> float:
    """Fit the codec to reconstruct clips (MSE in [-1, 1]); returns the mean loss of the last 50 steps.

    Every rank trains the same codec (same batches, same seed); :func:`train` then copies rank
    0's weights to the others so that accelerator non-determinism cannot make them drift apart.
    """
    device = device or torch.device("cpu")
    codec = policy.codec.to(device)
    codec.train()
    optimizer = torch.optim.AdamW(codec.parameters(), lr=options.codec_lr, weight_decay=0.0)
    recent: list[float] = []
    for step in range(options.codec_steps):
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(step, options.codec_steps, options.codec_lr, 50, 0.05)
        index = _batch(options.seed, 1, step, len(data), options.codec_batch_size)
        clips = frames_to_tensor(data.frames[index]).to(device)
        loss = (codec.decode(codec.encode(clips)) - clips).pow(2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(codec.parameters(), options.grad_clip)
        optimizer.step()
        recent = [*recent[-49:], loss.item()]
        if on_progress is not None:
            on_progress("codec", step + 1, options.codec_steps, {"recon": recent[-1]})
    codec.eval()
    for p in codec.parameters():
        p.requires_grad_(False)
    return float(np.mean(recent)) if recent else float("nan")


@torch.no_grad()
def encode_clips(policy: MetisPolicy, frames: np.ndarray, batch: int = 64) -> np.ndarray:
    """(N, C_lat, T', h', w') float32 raw codec latents of uint8 clips (on the codec's device)."""
    device = next(policy.codec.parameters()).device
    out = [
        policy.codec.encode(frames_to_tensor(frames[i : i + batch]).to(device)).cpu().numpy()
        for i in range(0, len(frames), batch)
    ]
    return np.concatenate(out).astype(np.float32)


# ---- the MoT ----------------------------------------------------------------------------


class _Batches:
    """Tensors of one training set, ready to index (latents normalised, text per command)."""

    def __init__(self, policy: MetisPolicy, data: TrainingData, latents: np.ndarray) -> None:
        stats = policy.stats
        self.latents = normalize_latents(torch.from_numpy(latents), stats)
        self.actions = torch.from_numpy(normalize_actions(data.poses, stats).astype(np.float32))
        if policy.config.task == "walk":
            ego, instructions = walk_vector(data.velocity, data.target, stats), [WALK_INSTRUCTION]
        else:
            ego = ego_vector(data.velocity, data.acceleration, data.command, stats)
            instructions = [instruction_for(c) for c in range(NUM_COMMANDS)]
        self.ego = torch.from_numpy(ego.astype(np.float32))
        self.command = torch.from_numpy(data.command.astype(np.int64))
        with torch.no_grad():
            self.text = policy.text(instructions).float()

    def __call__(self, index: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        idx = torch.from_numpy(index)
        return self.latents[idx], self.actions[idx], self.text[self.command[idx]], self.ego[idx]


def model_step(
    policy: MetisPolicy, batches: _Batches, optimizer: torch.optim.Optimizer, step: int, options: TrainOptions
) -> Losses:
    """One single-process optimiser step of the MoT on the batch and noise of ``step``.

    The benchmark's entry point; :func:`train` runs :func:`train_step`, which takes the same
    batch and noise (for one process, no accumulation) through the data loader.
    """
    for group in optimizer.param_groups:
        group["lr"] = learning_rate(step, options.steps, options.lr, options.warmup_steps, options.min_lr_ratio)
    latents, actions, text, ego = batches(_batch(options.seed, 2, step, len(batches.latents), options.batch_size))
    ctx = policy.model.context(text, ego)
    losses = flow_matching_loss(policy.model, latents, actions, ctx, _generator(options.seed, 2, step), policy.config)
    optimizer.zero_grad(set_to_none=True)
    losses.total.backward()
    torch.nn.utils.clip_grad_norm_(policy.model.parameters(), options.grad_clip)
    optimizer.step()
    return losses


def make_optimizer(policy: MetisPolicy, options: TrainOptions) -> torch.optim.AdamW:
    """AdamW over the MoT (the codec and the text table are frozen)."""
    return torch.optim.AdamW(policy.model.parameters(), lr=options.lr, weight_decay=options.weight_decay)


# ---- where and how this process trains -----------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Runtime:
    """This process's place in the job and its numerics.

    Attributes:
        env: Rank and world size.
        device: This rank's device.
        dtype: Autocast dtype of the MoT forward (float32: no autocast).
        sharding: ``none`` (one process), ``ddp`` or ``fsdp``.
        checkpointing: Activation checkpointing of the MoT layers.
    """

    env: DistEnv
    device: torch.device
    dtype: torch.dtype
    sharding: str
    checkpointing: bool


def make_runtime(options: TrainOptions, config: MetisConfig, env: DistEnv | None = None) -> Runtime:
    """Resolve ``device``, ``dtype``, ``sharding`` and checkpointing; joins the process group under torchrun."""
    env = env or DistEnv.from_env()
    # gloo and nccl are the backends torchrun jobs use, so training runs on CPUs and CUDA GPUs
    device = dist_util.init_process_group(env, resolve_device(options.device, kinds=("cpu", "cuda")))
    sharding = dist_util.resolve_sharding(options.sharding, config.preset) if env.distributed else "none"
    checkpointing = dist_util.resolve_checkpointing(options.activation_checkpointing, config.preset)
    return Runtime(env, device, resolve_dtype(options.dtype, device), sharding, checkpointing)


# ---- the data loader ----------------------------------------------------------------------


def global_batch_size(options: TrainOptions, world_size: int) -> int:
    """Samples per optimiser step over the whole job: ``batch_size * grad_accum * world_size``."""
    return options.batch_size * options.grad_accum * world_size


def check_batch(options: TrainOptions, num_samples: int, world_size: int) -> None:
    """Every rank and micro-batch must get ``batch_size`` samples, so the global batch must fit the data.

    (One process without accumulation keeps the old behaviour: a batch larger than the data is
    the whole data.)

    Raises:
        ValueError: The global batch exceeds the number of samples.
    """
    size = global_batch_size(options, world_size)
    if size > num_samples and size != options.batch_size:
        raise ValueError(
            f"global batch {size} (batch_size {options.batch_size} x grad_accum {options.grad_accum} x "
            f"world size {world_size}): expected at most the {num_samples} training samples"
        )


def _step_noise(seed: int, step: int, size: int, batches: _Batches, shift: float) -> tuple[torch.Tensor, ...]:
    """The noise and flow times of step ``step``'s whole global batch, in the order the loss used to draw them."""
    generator = _generator(seed, 2, step)
    dtype = batches.latents.dtype
    noise_v = torch.randn((size, *batches.latents.shape[1:]), generator=generator, dtype=dtype)
    noise_a = torch.randn((size, *batches.actions.shape[1:]), generator=generator, dtype=dtype)
    s_v = sample_flow_time(size, shift, generator, dtype)
    s_a = sample_flow_time(size, shift, generator, dtype)  # independent of s_v, as Fast-WAM
    return noise_v, noise_a, s_v, s_a


class StepBatches(torch.utils.data.Dataset):
    """Item ``k``: this rank's shard of step ``k``'s global batch and its noise, as CPU tensors.

    Step ``k``'s global batch is a fixed draw of ``batch_size * grad_accum * W`` samples seeded
    by ``(seed, k)``; rank ``r`` gets its ``r``-th contiguous ``1/W`` (disjoint from the others').
    This replaces ``DistributedSampler``, whose shuffle is per epoch and pads the last batch:
    here the draw is per step, so it does not depend on W and resumes at any step.

    Item: (latents, actions, text, ego, noise_v, noise_a, s_v, s_a), each with
    ``batch_size * grad_accum`` rows (fewer for one process when the data is smaller).
    """

    def __init__(self, batches: _Batches, options: TrainOptions, config: MetisConfig, env: DistEnv) -> None:
        self.batches, self.options, self.shift, self.env = batches, options, config.train_shift, env

    def __len__(self) -> int:
        return self.options.steps

    def __getitem__(self, step: int) -> tuple[torch.Tensor, ...]:
        n, size = len(self.batches.latents), global_batch_size(self.options, self.env.world_size)
        index = _batch(self.options.seed, 2, step, n, size)
        noise = _step_noise(self.options.seed, step, len(index), self.batches, self.shift)
        per_rank = len(index) // self.env.world_size
        shard = slice(self.env.rank * per_rank, (self.env.rank + 1) * per_rank)
        return (*self.batches(index[shard]), *(t[shard] for t in noise))


class _Steps(torch.utils.data.Sampler[int]):
    """Steps ``start .. stop - 1`` in order (a resumed run starts at its saved step)."""

    def __init__(self, start: int, stop: int) -> None:
        self.start, self.stop = start, stop

    def __iter__(self) -> Iterator[int]:
        return iter(range(self.start, self.stop))

    def __len__(self) -> int:
        return self.stop - self.start


def make_loader(dataset: StepBatches, start: int, workers: int, device: torch.device) -> torch.utils.data.DataLoader:
    """Steps from ``start``, prepared by ``workers`` processes ahead of the training loop (pinned on CUDA)."""
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=None,  # an item is already one step's batch
        sampler=_Steps(start, dataset.options.steps),
        num_workers=workers,
        pin_memory=device.type == "cuda",
        prefetch_factor=4 if workers else None,
    )


# ---- one optimiser step ---------------------------------------------------------------------


class _StepModule(nn.Module):
    """The context plus the MoT forward as one module, the unit DDP and FSDP wrap."""

    def __init__(self, model: MetisModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, noisy: torch.Tensor, s_v, noisy_actions, s_a, text, ego) -> tuple[torch.Tensor, torch.Tensor]:
        return self.model(noisy, s_v, noisy_actions, s_a, self.model.context(text, ego))


def _micro_loss(module: nn.Module, micro: list[torch.Tensor], config: MetisConfig, rt: Runtime) -> Losses:
    """The joint flow-matching loss of one micro-batch (the forward under autocast, the loss in float32)."""
    latents, actions, text, ego, noise_v, noise_a, s_v, s_a = (t.to(rt.device, non_blocking=True) for t in micro)
    noisy = interpolate(latents, noise_v, s_v)
    noisy[:, :, 0] = latents[:, :, 0]  # the current frame is given, clean
    noisy_actions = interpolate(actions, noise_a, s_a)
    with autocast(rt.device, rt.dtype):
        video_out, action_out = module(noisy, s_v, noisy_actions, s_a, text, ego)
    return joint_loss(video_out.float(), action_out.float(), latents, noise_v, actions, noise_a, config)


def train_step(
    module: nn.Module,
    item: tuple[torch.Tensor, ...],
    optimizer: torch.optim.Optimizer,
    step: int,
    options: TrainOptions,
    config: MetisConfig,
    rt: Runtime,
    scaler: torch.amp.GradScaler | None = None,
) -> list[float]:
    """One optimiser step on this rank's shard ``item``; returns its mean (total, action, video) loss.

    The shard is split into ``grad_accum`` micro-batches; each loss is divided by ``grad_accum``
    so the accumulated gradient is the shard's mean, and DDP / FSDP average it over the ranks
    (synchronising only after the last micro-batch): the gradient of the global batch's mean loss.
    """
    for group in optimizer.param_groups:
        group["lr"] = learning_rate(step, options.steps, options.lr, options.warmup_steps, options.min_lr_ratio)
    k = options.grad_accum
    micro = [t.split(len(item[0]) // k) for t in item]
    optimizer.zero_grad(set_to_none=True)
    total = torch.zeros(3, device=rt.device)
    for j in range(k):
        with dist_util.no_sync(module, sync=j == k - 1):
            losses = _micro_loss(module, [t[j] for t in micro], config, rt)
            loss = losses.total / k if k > 1 else losses.total
            (scaler.scale(loss) if scaler is not None else loss).backward()
        total = total + torch.stack([losses.total, losses.action, losses.video]).detach()
    params = [p for group in optimizer.param_groups for p in group["params"]]
    if scaler is not None:
        scaler.unscale_(optimizer)  # clip the true gradients, not the scaled ones
    if options.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(params, options.grad_clip)
    if scaler is not None:
        scaler.step(optimizer)
        scaler.update()
    else:
        optimizer.step()
    return (total / k).tolist() if k > 1 else total.tolist()


def _checkpoint_layers(model: MetisModel, on: bool) -> None:
    """Recompute each MoT layer in the backward pass (``on``), or restore the plain layer.

    The layer is wrapped rather than the blocks because a layer runs both experts' blocks through
    their ``qkv`` and ``finish`` methods around the shared attention, never their ``forward``.
    """
    model.__dict__.pop("_layer", None)  # an instance attribute shadows MetisModel._layer
    if on:
        layer = model._layer

        def checkpointed(*args: Any, **kwargs: Any) -> Any:
            return torch.utils.checkpoint.checkpoint(layer, *args, use_reentrant=False, **kwargs)

        model._layer = checkpointed


# ---- training state ---------------------------------------------------------------------


def save_state(directory: Path, policy: MetisPolicy, optimizer: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """The resumable state: a checkpoint, the optimizer moments and the progress, in ``directory``."""
    _write_state(directory, policy, optimizer.state_dict(), state)


def _write_state(directory: Path, policy: MetisPolicy, opt: dict[str, Any], state: dict[str, Any]) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    save_checkpoint(policy, directory, metadata=state.get("metadata", {}))
    tensors = {f"{i}.{k}": v.contiguous() for i, s in opt["state"].items() for k, v in s.items()}
    tmp = directory / f".optimizer.safetensors.tmp-{os.getpid()}"
    safetensors.torch.save_file(tensors, str(tmp))
    os.replace(tmp, directory / "optimizer.safetensors")
    doc = {**state, "param_groups": opt["param_groups"]}
    tmp = directory / f".progress.json.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True))
    os.replace(tmp, directory / "progress.json")


def _read_state(directory: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(progress document, optimizer state dict keyed by parameter index)."""
    doc = json.loads((directory / "progress.json").read_text())
    tensors = safetensors.torch.load_file(str(directory / "optimizer.safetensors"))
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        index, name = key.split(".", 1)
        state.setdefault(int(index), {})[name] = value
    return doc, {"state": state, "param_groups": doc["param_groups"]}


def load_optimizer_state(directory: Path, optimizer: torch.optim.Optimizer) -> dict[str, Any]:
    """Restore the optimizer from ``directory``; returns the progress document."""
    doc, opt = _read_state(directory)
    optimizer.load_state_dict(opt)
    return doc


def _param_names(policy: MetisPolicy) -> list[str]:
    """Fully qualified names of the optimizer's parameters in the training module, by index."""
    return [f"model.{name}" for name, _ in policy.model.named_parameters()]


def _by_name(opt: dict[str, Any], names: list[str]) -> dict[str, Any]:
    """An index-keyed optimizer state dict keyed by parameter name instead (FSDP's full format)."""
    groups = [{**g, "params": [names[i] for i in g["params"]]} for g in opt["param_groups"]]
    return {"state": {names[i]: s for i, s in opt["state"].items()}, "param_groups": groups}


def _by_index(opt: dict[str, Any], names: list[str]) -> dict[str, Any]:
    """The inverse of :func:`_by_name`."""
    index = {name: i for i, name in enumerate(names)}
    groups = [{**g, "params": [index[n] for n in g["params"]]} for g in opt["param_groups"]]
    return {"state": {index[n]: s for n, s in opt["state"].items()}, "param_groups": groups}


def _host_policy(policy: MetisPolicy, state: dict[str, torch.Tensor]) -> MetisPolicy:
    """The policy with an unsharded CPU copy of the MoT built from a full state dict."""
    with torch.device("meta"):
        model = MetisModel(policy.config)
    model.load_state_dict({k.removeprefix("model."): v.detach().cpu() for k, v in state.items()}, assign=True)
    return dataclasses.replace(policy, model=model.eval())


def _gather_policy(policy: MetisPolicy, module: nn.Module, rt: Runtime) -> MetisPolicy:
    """What rank 0 saves: the policy itself on a CPU, else a full CPU copy (a collective under FSDP)."""
    if rt.sharding == "fsdp":
        state = dist_util.full_model_state(module)
        return _host_policy(policy, state) if rt.env.is_main else policy
    if rt.device.type != "cpu":
        return _host_policy(policy, policy.model.state_dict())
    return policy.eval()


def _save(directory: Path, policy, module, optimizer, progress: dict[str, Any], rt: Runtime) -> None:
    """Rank 0 writes the training state; every rank takes part in gathering it and waits for the write."""
    saved = _gather_policy(policy, module, rt)
    if rt.sharding == "fsdp":
        opt = dist_util.full_optimizer_state(module, optimizer)
        opt = _by_index(opt, _param_names(policy)) if rt.env.is_main else opt
    else:
        opt = optimizer.state_dict()
    if rt.env.is_main:
        _write_state(directory, saved, opt, progress)
    dist_util.barrier(rt.env)
    policy.model.train()


def _restore_optimizer(directory: Path, policy, module, optimizer, rt: Runtime) -> dict[str, Any]:
    """Load the saved optimizer state into this rank's (possibly sharded) optimizer."""
    if rt.sharding != "fsdp":
        return load_optimizer_state(directory, optimizer)
    doc, opt = _read_state(directory)
    dist_util.load_full_optimizer_state(module, optimizer, _by_name(opt, _param_names(policy)))
    return doc


# ---- the whole run ----------------------------------------------------------------------


def _wrap_model(policy: MetisPolicy, rt: Runtime) -> nn.Module:
    """The MoT on its device, with activation checkpointing if asked, under DDP or FSDP in a job."""
    model = policy.model.to(rt.device)
    _checkpoint_layers(model, rt.checkpointing)
    blocks = [*model.video.blocks, *model.action.blocks]
    return dist_util.wrap(_StepModule(model), rt.sharding, rt.env, rt.device, blocks)


def _model_phase(
    policy: MetisPolicy,
    batches: _Batches,
    options: TrainOptions,
    state_dir: Path,
    start: dict[str, Any],
    on_progress: Progress | None,
    elapsed: Callable[[], float],
    rt: Runtime,
) -> tuple[dict[str, Any], nn.Module]:
    module = _wrap_model(policy, rt)
    optimizer = make_optimizer(policy, options)  # after wrapping: FSDP replaces the parameters
    progress = start
    if progress.get("step", 0) > 0:
        progress = _restore_optimizer(state_dir, policy, module, optimizer, rt)
    scaler = torch.amp.GradScaler(rt.device.type) if rt.dtype == torch.float16 else None
    policy.model.train()
    history = progress.setdefault("history", [])
    first = progress.get("step", 0)
    loader = make_loader(StepBatches(batches, options, policy.config, rt.env), first, options.loader_workers, rt.device)
    clock, samples = time.perf_counter(), 0
    for step, item in zip(range(first, options.steps), loader, strict=True):
        values = train_step(module, item, optimizer, step, options, policy.config, rt, scaler)
        values = dist_util.mean_over_ranks(values, rt.env, rt.device)
        samples += len(item[0]) * rt.env.world_size
        rate = samples / max(time.perf_counter() - clock, 1e-9)
        metrics = {"loss": values[0], "action": values[1], "video": values[2], "samples_s": rate}
        history.append([step, *values])
        if on_progress is not None:
            on_progress("model", step + 1, options.steps, metrics)
        progress["step"], progress["samples_per_s"] = step + 1, round(rate, 2)
        if options.save_every and (step + 1) % options.save_every == 0 and step + 1 < options.steps:
            progress["elapsed_s"] = elapsed()
            _save(state_dir, policy, module, optimizer, progress, rt)
    _checkpoint_layers(policy.model, False)
    policy.model.eval()
    return progress, module


def _prepare(
    policy: MetisPolicy, data: TrainingData, options: TrainOptions, state_dir: Path, resume: bool, on_progress, rt
):
    """The codec (trained or restored), the latents and the statistics; returns the resume point."""
    progress: dict[str, Any] = {"step": 0}
    if resume and (state_dir / "progress.json").is_file():
        from agents.metis.checkpoint import load_checkpoint

        saved = load_checkpoint(state_dir)
        policy.codec.load_state_dict(saved.codec.state_dict())
        policy.model.load_state_dict(saved.model.state_dict())
        policy.stats = saved.stats
        progress = json.loads((state_dir / "progress.json").read_text())
        policy.codec.to(rt.device).eval()
        for p in policy.codec.parameters():
            p.requires_grad_(False)
        return encode_clips(policy, data.frames), progress
    progress["codec_loss"] = train_codec(policy, data, options, on_progress, rt.device)
    dist_util.broadcast_module(policy.codec, rt.env, rt.device)  # rank 0's codec everywhere
    latents = encode_clips(policy, data.frames)
    # a walker's second ego pair is its target (see NormStats)
    second = data.target if policy.config.task == "walk" else data.acceleration
    policy.stats = fit_stats(data.velocity, second, data.poses, latents)
    return latents, progress


def train(
    data: TrainingData,
    config: MetisConfig,
    options: TrainOptions,
    out: str | os.PathLike,
    *,
    resume: bool = False,
    on_progress: Progress | None = None,
    metadata: dict[str, Any] | None = None,
) -> MetisPolicy:
    """Train a policy and save it as a checkpoint in ``out`` (training state in ``out/train_state``).

    Under ``torchrun`` every rank calls this with the same arguments: it joins the process group
    (and leaves it again if it joined it), only rank 0 reports progress and writes files, and
    rank 0 returns the full policy (other ranks return theirs, sharded under FSDP). ``out`` must
    be on a file system every node sees for ``resume``.

    Args:
        data: Training samples.
        config: Model configuration (preset and mask).
        options: Optimisation settings.
        out: Output directory.
        resume: Continue from ``out/train_state`` when it exists (else start fresh).
        on_progress: Called after every codec and MoT step (on rank 0).
        metadata: Extra training metadata for the checkpoint (suite, command line, ...).

    Raises:
        ValueError: Invalid data, an unknown device or dtype, or a global batch larger than the data.
    """
    data.validate(config)
    joins = not torch.distributed.is_initialized()
    rt = make_runtime(options, config)
    try:
        check_batch(options, len(data), rt.env.world_size)
        return _train(data, config, options, Path(out), resume, on_progress if rt.env.is_main else None, metadata, rt)
    finally:
        if joins:
            dist_util.shutdown(rt.env)


def _run_metadata(options: TrainOptions, data: TrainingData, rt: Runtime) -> dict[str, Any]:
    return {
        "options": dataclasses.asdict(options),
        "num_samples": len(data),
        "num_scenes": len(np.unique(data.scene_ids)),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "world_size": rt.env.world_size,
        "global_batch": global_batch_size(options, rt.env.world_size),
        "device": str(rt.device),
        "dtype": str(rt.dtype).removeprefix("torch."),
        "sharding": rt.sharding,
        "activation_checkpointing": rt.checkpointing,
    }


def _train(data, config, options, out: Path, resume, on_progress, metadata, rt: Runtime) -> MetisPolicy:
    state_dir = out / STATE_DIR
    started = time.perf_counter()
    torch.manual_seed(options.seed)
    policy = MetisPolicy.create(config, seed=options.seed)
    latents, progress = _prepare(policy, data, options, state_dir, resume, on_progress, rt)
    policy.codec.cpu()  # frozen from here on; the checkpoint and the text table live on the CPU
    resumed_from = int(progress.get("step", 0))
    base = float(progress.get("elapsed_s", 0.0))

    def elapsed() -> float:
        return round(base + time.perf_counter() - started, 1)

    meta = {**(metadata or {}), **_run_metadata(options, data, rt)}
    progress["metadata"] = meta
    batches = _Batches(policy, data, latents)
    progress, module = _model_phase(policy, batches, options, state_dir, progress, on_progress, elapsed, rt)
    history = np.array(progress["history"], dtype=np.float64).reshape(-1, 4)
    meta |= {
        "codec_loss": progress.get("codec_loss"),
        "steps": options.steps,
        "resumed_from_step": resumed_from,
        "final_loss": _tail_mean(history[:, 1]),
        "final_action_loss": _tail_mean(history[:, 2]),
        "final_video_loss": _tail_mean(history[:, 3]),
        "samples_per_s": progress.get("samples_per_s"),
        "wall_time_s": elapsed(),
    }
    final = _gather_policy(policy, module, rt)
    final.metadata = policy.metadata = meta
    if rt.env.is_main:
        save_checkpoint(final, out, metadata=meta)
    dist_util.barrier(rt.env)
    return final


def _tail_mean(values: np.ndarray, n: int = 50) -> float | None:
    return float(values[-n:].mean()) if len(values) else None
