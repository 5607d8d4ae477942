"""Training: the codec first, then the MoT with the joint flow-matching loss.

Everything is a pure function of the data, the options and the seed: step ``k`` draws its batch
and its noise from generators seeded with ``(seed, k)``, and the learning rate is a function of
``k``. A run resumed from its last saved state therefore ends with exactly the weights of an
uninterrupted run (tested). The training state (optimizer moments, step, loss history) is kept
in ``<out>/train_state/`` as safetensors plus JSON, like the checkpoint itself.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.torch
import torch

from agents.metis.checkpoint import save_checkpoint
from agents.metis.config import MetisConfig
from agents.metis.flow import Losses, flow_matching_loss
from agents.metis.normalization import (
    NUM_COMMANDS,
    ego_vector,
    fit_stats,
    frames_to_tensor,
    normalize_actions,
    normalize_latents,
)
from agents.metis.policy import MetisPolicy
from scenarios.scenario import instruction_for

STATE_DIR = "train_state"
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
    """

    frames: np.ndarray
    poses: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    command: np.ndarray
    scene_ids: np.ndarray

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
            "poses": ((n, config.num_waypoints, 3), None),
            "velocity": ((n, 2), None),
            "acceleration": ((n, 2), None),
            "command": ((n,), None),
            "scene_ids": ((n,), None),
        }
        for name, (shape, dtype) in expected.items():
            value = getattr(self, name)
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
        batch_size: Samples per MoT step.
        lr: Peak AdamW learning rate.
        weight_decay: AdamW weight decay (the paper's 0.01).
        warmup_steps: Linear warm-up before the cosine decay.
        min_lr_ratio: The cosine decays to ``lr * min_lr_ratio``.
        grad_clip: Global gradient-norm clip.
        codec_steps: Codec optimiser steps (run first; the codec is then frozen).
        codec_batch_size: Clips per codec step.
        codec_lr: Codec learning rate.
        save_every: Save the training state every this many MoT steps (0: only at the end).
        seed: Seeds the initialisation, every batch and every noise draw.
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

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "codec_batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainOptions.{name}: expected at least 1, found {getattr(self, name)}")
        if self.codec_steps < 0 or self.save_every < 0:
            raise ValueError("TrainOptions.codec_steps and save_every: expected non-negative values")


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
    policy: MetisPolicy, data: TrainingData, options: TrainOptions, on_progress: Progress | None = None
) -> float:
    """Fit the codec to reconstruct clips (MSE in [-1, 1]); returns the mean loss of the last 50 steps."""
    codec = policy.codec
    codec.train()
    optimizer = torch.optim.AdamW(codec.parameters(), lr=options.codec_lr, weight_decay=0.0)
    recent: list[float] = []
    for step in range(options.codec_steps):
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(step, options.codec_steps, options.codec_lr, 50, 0.05)
        clips = frames_to_tensor(data.frames[_batch(options.seed, 1, step, len(data), options.codec_batch_size)])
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
    """(N, C_lat, T', h', w') float32 raw codec latents of uint8 clips."""
    out = [policy.codec.encode(frames_to_tensor(frames[i : i + batch])).numpy() for i in range(0, len(frames), batch)]
    return np.concatenate(out).astype(np.float32)


# ---- the MoT ----------------------------------------------------------------------------


class _Batches:
    """Tensors of one training set, ready to index (latents normalised, text per command)."""

    def __init__(self, policy: MetisPolicy, data: TrainingData, latents: np.ndarray) -> None:
        stats = policy.stats
        self.latents = normalize_latents(torch.from_numpy(latents), stats)
        self.actions = torch.from_numpy(normalize_actions(data.poses, stats).astype(np.float32))
        ego = ego_vector(data.velocity, data.acceleration, data.command, stats)
        self.ego = torch.from_numpy(ego.astype(np.float32))
        self.command = torch.from_numpy(data.command.astype(np.int64))
        with torch.no_grad():
            self.text = policy.text([instruction_for(c) for c in range(NUM_COMMANDS)]).float()

    def __call__(self, index: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        idx = torch.from_numpy(index)
        return self.latents[idx], self.actions[idx], self.text[self.command[idx]], self.ego[idx]


def model_step(
    policy: MetisPolicy, batches: _Batches, optimizer: torch.optim.Optimizer, step: int, options: TrainOptions
) -> Losses:
    """One optimiser step of the MoT on the batch and noise of ``step``."""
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


# ---- training state ---------------------------------------------------------------------


def save_state(directory: Path, policy: MetisPolicy, optimizer: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """The resumable state: a checkpoint, the optimizer moments and the progress, in ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    save_checkpoint(policy, directory, metadata=state.get("metadata", {}))
    opt = optimizer.state_dict()
    tensors = {f"{i}.{k}": v.contiguous() for i, s in opt["state"].items() for k, v in s.items()}
    tmp = directory / f".optimizer.safetensors.tmp-{os.getpid()}"
    safetensors.torch.save_file(tensors, str(tmp))
    os.replace(tmp, directory / "optimizer.safetensors")
    doc = {**state, "param_groups": opt["param_groups"]}
    tmp = directory / f".progress.json.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True))
    os.replace(tmp, directory / "progress.json")


def load_optimizer_state(directory: Path, optimizer: torch.optim.Optimizer) -> dict[str, Any]:
    """Restore the optimizer from ``directory``; returns the progress document."""
    doc = json.loads((directory / "progress.json").read_text())
    tensors = safetensors.torch.load_file(str(directory / "optimizer.safetensors"))
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        index, name = key.split(".", 1)
        state.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": doc["param_groups"]})
    return doc


# ---- the whole run ----------------------------------------------------------------------


def _model_phase(
    policy: MetisPolicy,
    batches: _Batches,
    options: TrainOptions,
    state_dir: Path,
    start: dict[str, Any],
    on_progress: Progress | None,
    elapsed: Callable[[], float],
) -> dict[str, Any]:
    optimizer = make_optimizer(policy, options)
    progress = start
    if progress.get("step", 0) > 0:
        progress = load_optimizer_state(state_dir, optimizer)
    policy.model.train()
    history = progress.setdefault("history", [])
    for step in range(progress.get("step", 0), options.steps):
        losses = model_step(policy, batches, optimizer, step, options)
        metrics = {"loss": losses.total.item(), "action": losses.action.item(), "video": losses.video.item()}
        history.append([step, metrics["loss"], metrics["action"], metrics["video"]])
        if on_progress is not None:
            on_progress("model", step + 1, options.steps, metrics)
        progress["step"] = step + 1
        if options.save_every and (step + 1) % options.save_every == 0 and step + 1 < options.steps:
            progress["elapsed_s"] = elapsed()
            save_state(state_dir, policy.eval(), optimizer, progress)
            policy.model.train()
    policy.model.eval()
    return progress


def _prepare(
    policy: MetisPolicy, data: TrainingData, options: TrainOptions, state_dir: Path, resume: bool, on_progress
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
        policy.codec.eval()
        for p in policy.codec.parameters():
            p.requires_grad_(False)
        return encode_clips(policy, data.frames), progress
    progress["codec_loss"] = train_codec(policy, data, options, on_progress)
    latents = encode_clips(policy, data.frames)
    policy.stats = fit_stats(data.velocity, data.acceleration, data.poses, latents)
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

    Args:
        data: Training samples.
        config: Model configuration (preset and mask).
        options: Optimisation settings.
        out: Output directory.
        resume: Continue from ``out/train_state`` when it exists (else start fresh).
        on_progress: Called after every codec and MoT step.
        metadata: Extra training metadata for the checkpoint (suite, command line, ...).
    """
    data.validate(config)
    out = Path(out)
    state_dir = out / STATE_DIR
    started = time.perf_counter()
    torch.manual_seed(options.seed)
    policy = MetisPolicy.create(config, seed=options.seed)
    latents, progress = _prepare(policy, data, options, state_dir, resume, on_progress)
    resumed_from = int(progress.get("step", 0))
    base = float(progress.get("elapsed_s", 0.0))

    def elapsed() -> float:
        return round(base + time.perf_counter() - started, 1)

    meta = {
        **(metadata or {}),
        "options": dataclasses.asdict(options),
        "num_samples": len(data),
        "num_scenes": len(np.unique(data.scene_ids)),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }
    progress["metadata"] = meta
    progress = _model_phase(policy, _Batches(policy, data, latents), options, state_dir, progress, on_progress, elapsed)
    history = np.array(progress["history"], dtype=np.float64).reshape(-1, 4)
    meta |= {
        "codec_loss": progress.get("codec_loss"),
        "steps": options.steps,
        "resumed_from_step": resumed_from,
        "final_loss": _tail_mean(history[:, 1]),
        "final_action_loss": _tail_mean(history[:, 2]),
        "final_video_loss": _tail_mean(history[:, 3]),
        "wall_time_s": elapsed(),
    }
    policy.metadata = meta
    save_checkpoint(policy, out, metadata=meta)
    return policy


def _tail_mean(values: np.ndarray, n: int = 50) -> float | None:
    return float(values[-n:].mean()) if len(values) else None
