"""A trained Metis bundle: the MoT, the frozen codec and text encoder, and the statistics.

:class:`MetisPolicy` is the typed boundary between numpy observations and the model's tensors:
it turns camera frames, ego status and instructions into the current-frame latent and the
context, samples plans, and decodes predicted futures to images.

Device and precision: the MoT and the codec live on :attr:`MetisPolicy.device` (see
:meth:`MetisPolicy.to`); the text encoder, the normalisation statistics and every numpy boundary
stay on the CPU, and inputs are moved to the device where they meet the model. ``compute_dtype``
other than float32 runs the model under ``torch.autocast`` (:mod:`agents.metis.device`) with
float32 weights. On the CPU in float32 every tensor is where it always was (a ``.to`` to the
tensor's own device and dtype returns the tensor itself), so the arithmetic is unchanged.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from agents.metis.codec import CausalCodec
from agents.metis.config import MetisConfig
from agents.metis.device import autocast
from agents.metis.model import MetisModel
from agents.metis.normalization import (
    NormStats,
    denormalize_actions,
    denormalize_latents,
    ego_vector,
    frames_to_tensor,
    normalize_latents,
    resize_frames,
    tensor_to_frames,
    walk_vector,
)
from agents.metis.sampling import sample_actions, sample_with_video
from agents.metis.text import BuiltinTextEncoder


@dataclasses.dataclass(frozen=True)
class PlanOutput:
    """Sampled plans.

    Attributes:
        poses: (B, N, 8, 3) float64 plans (x, y, heading) in each observation's ego frame
            ((B, N, 5, 2) waypoints for a walking model).
        future: (B * N, C_lat, T' - 1, h', w') normalised predicted future latents, or None
            (action-only inference never creates them).
    """

    poses: np.ndarray
    future: Tensor | None = None


@dataclasses.dataclass
class MetisPolicy:
    """Everything inference needs.

    Attributes:
        config: Model dimensions and defaults.
        model: The MoT.
        codec: Frozen image codec.
        text: Frozen text encoder (a module for ``builtin``; a callable for T5).
        stats: Normalisation statistics.
        metadata: Training metadata from the checkpoint.
        sha256: The weights file's digest, when loaded from disk.
        compute_dtype: Precision of the forward passes: float32 (no autocast), or bfloat16 or
            float16 under ``torch.autocast``; the weights stay in their own dtype.
        compiled: Whether :meth:`compile` replaced the MoT's entry points with compiled ones.
    """

    config: MetisConfig
    model: MetisModel
    codec: CausalCodec
    text: Any
    stats: NormStats
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)
    sha256: str | None = None
    compute_dtype: torch.dtype = torch.float32
    compiled: bool = False

    @classmethod
    def create(cls, config: MetisConfig, stats: NormStats | None = None, seed: int = 0) -> MetisPolicy:
        """A freshly initialised policy (identity statistics unless given)."""
        torch.manual_seed(seed)
        c = config.latent_channels
        shape = (config.num_waypoints, config.action_channels)
        stats = stats or NormStats(np.zeros(4), np.ones(4), np.zeros(shape), np.ones(shape), np.zeros(c), np.ones(c))
        return cls(config, MetisModel(config), CausalCodec(config), BuiltinTextEncoder(config, seed), stats)

    def eval(self) -> MetisPolicy:
        """Inference mode for every module."""
        for module in (self.model, self.codec, self.text):
            if isinstance(module, torch.nn.Module):
                module.eval()
        return self

    @property
    def dtype(self) -> torch.dtype:
        """The MoT's parameter dtype."""
        return next(self.model.parameters()).dtype

    @property
    def device(self) -> torch.device:
        """Where the MoT (and the codec) run."""
        return next(self.model.parameters()).device

    def to(self, device: torch.device | str, compute_dtype: torch.dtype | None = None) -> MetisPolicy:
        """Move the MoT and the codec to ``device`` (in place), optionally setting ``compute_dtype``.

        The built-in text encoder stays on the CPU: it assembles its tokens in a CPU tensor
        row by row, and its output is moved to the device with the ego token (a T5 encoder is
        a callable of its own, on the CPU too).

        Returns:
            ``self``, for chaining.
        """
        self.model.to(device)
        self.codec.to(device)
        if compute_dtype is not None:
            self.compute_dtype = compute_dtype
        return self

    def compile(self, **options: Any) -> MetisPolicy:
        """``torch.compile`` the MoT's inference entry points (``prefill``, ``action_output``, ``joint_output``).

        They are compiled as bound methods stored on the model instance, so the module, its
        ``state_dict`` and checkpoints are untouched; the first plan pays the compilation. Compiled
        kernels fuse operations and round differently from eager ones: plans are close to, not
        bit-identical with, the eager plans.

        Args:
            **options: Passed to ``torch.compile`` (e.g. ``mode="reduce-overhead"``).

        Returns:
            ``self``, for chaining.
        """
        for name in ("prefill", "action_output", "joint_output"):
            setattr(self.model, name, torch.compile(getattr(self.model, name), **options))
        self.compiled = True
        return self

    @torch.no_grad()
    def encode_current(self, images: np.ndarray) -> Tensor:
        """(B, H, W, 3) uint8 camera frames -> (B, C_lat, 1, h', w') normalised latents, on the device."""
        small = resize_frames(images, self.config.image_height, self.config.image_width)
        with autocast(self.device, self.compute_dtype):
            latent = self.codec.encode_current(frames_to_tensor(small, self.dtype).to(self.device))
        # The statistics are CPU tensors built from numpy: normalise on the CPU (a small tensor,
        # C_lat x h' x w' per frame) in float32, then hand the latent back to the device.
        return normalize_latents(latent.cpu().to(self.dtype), self.stats).to(self.device)

    @torch.no_grad()
    def context(
        self, velocity: np.ndarray, acceleration: np.ndarray, command: np.ndarray, instructions: Sequence[str]
    ) -> Tensor:
        """(B, L + 1, text_dim) context: instruction tokens plus the ego-state token."""
        ego = torch.as_tensor(ego_vector(velocity, acceleration, command, self.stats), dtype=self.dtype)
        text = self.text(list(instructions)).to(self.device, self.dtype)
        with autocast(self.device, self.compute_dtype):
            return self.model.context(text, ego.to(self.device))

    @torch.no_grad()
    def walk_context(self, velocity: np.ndarray, target: np.ndarray, instructions: Sequence[str]) -> Tensor:
        """(B, L + 1, text_dim) context of a walker: instruction tokens plus the target-and-motion token."""
        ego = torch.as_tensor(walk_vector(velocity, target, self.stats), dtype=self.dtype)
        text = self.text(list(instructions)).to(self.device, self.dtype)
        with autocast(self.device, self.compute_dtype):
            return self.model.context(text, ego.to(self.device))

    @torch.no_grad()
    def plan(
        self,
        current: Tensor,
        ctx_raw: Tensor,
        noise: Tensor,
        steps: int,
        *,
        cache: bool = True,
        with_video: bool = False,
        video_noise: Tensor | None = None,
    ) -> PlanOutput:
        """Sample plans from ``noise`` (B, N, 8, 3); see :mod:`agents.metis.sampling`.

        The noise may be drawn anywhere (the agent draws it on the CPU, per scene, so it does not
        depend on the device's random number generator); it is moved to the device here. The
        Euler state stays in the weights' dtype under autocast, and the poses come back as float64
        numpy on the CPU.
        """
        b, n = noise.shape[:2]
        flat = noise.reshape(b * n, *noise.shape[2:]).to(self.device, self.dtype)
        with autocast(self.device, self.compute_dtype):
            if with_video:
                if video_noise is None:
                    raise ValueError("with_video=True needs video_noise of shape (B * N, C_lat, T' - 1, h', w')")
                video = video_noise.to(self.device, self.dtype)
                actions, future = sample_with_video(self.model, current, ctx_raw, flat, video, steps, cache=cache)
            else:
                actions, future = sample_actions(self.model, current, ctx_raw, flat, steps, cache=cache), None
        # .cpu() before .double(): MPS has no float64, and the widening is exact either way.
        poses = denormalize_actions(actions.cpu().double().numpy(), self.stats)
        return PlanOutput(poses.reshape(b, n, *poses.shape[1:]), future)

    def video_noise_shape(self, batch: int) -> tuple[int, ...]:
        """Shape of the future-latent noise for ``batch`` samples."""
        h, w = self.config.latent_size
        return (batch, self.config.latent_channels, self.config.latent_frames - 1, h, w)

    @torch.no_grad()
    def decode(self, current: Tensor, future: Tensor) -> np.ndarray:
        """(B, 9, H, W, 3) uint8 frames from normalised current (B, ...) and future latents."""
        latents = torch.cat([current.to(future.dtype), future], dim=2)
        raw = denormalize_latents(latents.cpu().to(self.dtype), self.stats).to(self.device)  # CPU statistics
        with autocast(self.device, self.compute_dtype):
            images = self.codec.decode(raw)
        return tensor_to_frames(images.cpu())
