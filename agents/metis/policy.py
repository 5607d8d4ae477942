"""A trained Metis bundle: the MoT, the frozen codec and text encoder, and the statistics.

:class:`MetisPolicy` is the typed boundary between numpy observations and the model's tensors:
it turns camera frames, ego status and instructions into the current-frame latent and the
context, samples plans, and decodes predicted futures to images.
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
)
from agents.metis.sampling import sample_actions, sample_with_video
from agents.metis.text import BuiltinTextEncoder


@dataclasses.dataclass(frozen=True)
class PlanOutput:
    """Sampled plans.

    Attributes:
        poses: (B, N, 8, 3) float64 plans (x, y, heading) in each observation's ego frame.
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
    """

    config: MetisConfig
    model: MetisModel
    codec: CausalCodec
    text: Any
    stats: NormStats
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)
    sha256: str | None = None

    @classmethod
    def create(cls, config: MetisConfig, stats: NormStats | None = None, seed: int = 0) -> MetisPolicy:
        """A freshly initialised policy (identity statistics unless given)."""
        torch.manual_seed(seed)
        c = config.latent_channels
        stats = stats or NormStats(np.zeros(4), np.ones(4), np.zeros((8, 3)), np.ones((8, 3)), np.zeros(c), np.ones(c))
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

    @torch.no_grad()
    def encode_current(self, images: np.ndarray) -> Tensor:
        """(B, H, W, 3) uint8 camera frames -> (B, C_lat, 1, h', w') normalised latents."""
        small = resize_frames(images, self.config.image_height, self.config.image_width)
        latent = self.codec.encode_current(frames_to_tensor(small, self.dtype))
        return normalize_latents(latent, self.stats)

    @torch.no_grad()
    def context(
        self, velocity: np.ndarray, acceleration: np.ndarray, command: np.ndarray, instructions: Sequence[str]
    ) -> Tensor:
        """(B, L + 1, text_dim) context: instruction tokens plus the ego-state token."""
        ego = torch.as_tensor(ego_vector(velocity, acceleration, command, self.stats), dtype=self.dtype)
        return self.model.context(self.text(list(instructions)).to(self.dtype), ego)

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
        """Sample plans from ``noise`` (B, N, 8, 3); see :mod:`agents.metis.sampling`."""
        b, n = noise.shape[:2]
        flat = noise.reshape(b * n, *noise.shape[2:]).to(self.dtype)
        if with_video:
            if video_noise is None:
                raise ValueError("with_video=True needs video_noise of shape (B * N, C_lat, T' - 1, h', w')")
            actions, future = sample_with_video(self.model, current, ctx_raw, flat, video_noise, steps, cache=cache)
        else:
            actions, future = sample_actions(self.model, current, ctx_raw, flat, steps, cache=cache), None
        poses = denormalize_actions(actions.double().numpy(), self.stats)
        return PlanOutput(poses.reshape(b, n, *poses.shape[1:]), future)

    def video_noise_shape(self, batch: int) -> tuple[int, ...]:
        """Shape of the future-latent noise for ``batch`` samples."""
        h, w = self.config.latent_size
        return (batch, self.config.latent_channels, self.config.latent_frames - 1, h, w)

    @torch.no_grad()
    def decode(self, current: Tensor, future: Tensor) -> np.ndarray:
        """(B, 9, H, W, 3) uint8 frames from normalised current (B, ...) and future latents."""
        latents = torch.cat([current.to(future.dtype), future], dim=2)
        return tensor_to_frames(self.codec.decode(denormalize_latents(latents, self.stats)))
