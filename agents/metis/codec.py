"""A small causal convolutional image codec (the tiny preset's stand-in for Wan2.2's VAE).

Each frame is encoded by the same stride-2 conv stack (``spatial_stride`` per side). The
current frame becomes latent frame 0 *alone*; each following group of ``temporal_group``
future frames is channel-stacked into one latent frame. Latent frame 0 therefore depends on the
current frame only (causal in time), and encoding the current frame alone gives exactly the
training latent frame 0, which is what action-only inference relies on. It is a plain
deterministic autoencoder (the "posterior mean" is the code), trained first and then frozen.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from agents.metis.config import MetisConfig


def _down(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 4, stride=2, padding=1), nn.GELU(), nn.Conv2d(cout, cout, 3, padding=1), nn.GELU()
    )


def _up(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 4, stride=2, padding=1), nn.GELU(), nn.Conv2d(cout, cout, 3, padding=1), nn.GELU()
    )


class CausalCodec(nn.Module):
    """Frames (B, T, 3, H, W) in [-1, 1] <-> latents (B, C_lat, T', H / s, W / s).

    Args:
        config: Latent channels, stride, temporal group and stage widths.
    """

    def __init__(self, config: MetisConfig) -> None:
        super().__init__()
        self.group = config.temporal_group
        widths = config.codec_channels
        feat = widths[-1]
        self.feat = feat
        self.encoder = nn.Sequential(*(_down(cin, cout) for cin, cout in zip((3, *widths[:-1]), widths, strict=True)))
        self.current_proj = nn.Conv2d(feat, config.latent_channels, 3, padding=1)
        self.group_proj = nn.Conv2d(self.group * feat, config.latent_channels, 3, padding=1)
        self.current_unproj = nn.Conv2d(config.latent_channels, feat, 3, padding=1)
        self.group_unproj = nn.Conv2d(config.latent_channels, self.group * feat, 3, padding=1)
        ups = tuple(reversed(widths))
        self.decoder = nn.Sequential(*(_up(cin, cout) for cin, cout in zip(ups, (*ups[1:], ups[-1]), strict=True)))
        self.to_rgb = nn.Conv2d(ups[-1], 3, 3, padding=1)

    def encode_current(self, frame: Tensor) -> Tensor:
        """(B, 3, H, W) current frame -> (B, C_lat, 1, h', w') latent frame 0."""
        return self.current_proj(self.encoder(frame)).unsqueeze(2)

    def encode(self, frames: Tensor) -> Tensor:
        """(B, 1 + k * group, 3, H, W) clip -> (B, C_lat, 1 + k, h', w')."""
        b, t = frames.shape[:2]
        if (t - 1) % self.group != 0:
            raise ValueError(f"frames: expected 1 + k * {self.group} frames, found {t}")
        current = self.encode_current(frames[:, 0])
        if t == 1:
            return current
        feats = self.encoder(frames[:, 1:].flatten(0, 1))
        feats = feats.view(b, (t - 1) // self.group, self.group * self.feat, *feats.shape[-2:])
        future = self.group_proj(feats.flatten(0, 1)).view(b, -1, current.shape[1], *feats.shape[-2:])
        return torch.cat([current, future.transpose(1, 2)], dim=2)

    def decode(self, latents: Tensor) -> Tensor:
        """(B, C_lat, T', h', w') -> (B, 1 + (T' - 1) * group, 3, H, W) in about [-1, 1]."""
        b, _, frames, h, w = latents.shape
        parts = [self.current_unproj(latents[:, :, 0])]
        if frames > 1:
            future = latents[:, :, 1:].transpose(1, 2).flatten(0, 1)
            parts.append(self.group_unproj(future).view(b * (frames - 1) * self.group, self.feat, h, w))
        images = self.to_rgb(self.decoder(torch.cat(parts, dim=0)))
        current, future_images = images[:b].unsqueeze(1), images[b:].view(b, -1, *images.shape[1:])
        return torch.cat([current, future_images], dim=1)
