"""Flow matching: interpolation, timestep sampling, the Euler schedule and the joint loss.

Conventions (METIS_MODEL.md 3.1): flow time ``s`` runs from 0 (pure noise) to 1 (data),
``x_s = (1 - s) eps + s x``, the velocity is ``x - eps`` and Euler steps go up in ``s``. The
network sees Wan's timestep ``1000 (1 - s)``; with ``wan_sign`` it predicts Wan's ``eps - x``
and the velocity is its negative, so a Wan step ``x + out * d_sigma`` equals a Metis step
``x + v * d_s``.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from agents.metis.config import MetisConfig


def shift_sigma(u: Tensor, shift: float) -> Tensor:
    """Fast-WAM's timestep shift ``phi(u) = shift u / (1 + (shift - 1) u)`` (identity at 1)."""
    return shift * u / (1.0 + (shift - 1.0) * u)


def sample_flow_time(batch: int, shift: float, generator: torch.Generator, dtype=torch.float32) -> Tensor:
    """(batch,) training flow times: ``s = 1 - phi(u)``, ``u ~ U(0, 1)``."""
    u = torch.rand(batch, generator=generator, dtype=torch.float64)
    return (1.0 - shift_sigma(u, shift)).to(dtype)


def schedule(steps: int, shift: float) -> Tensor:
    """(steps + 1,) float64 flow times ``s_k = 1 - phi(1 - k / K)``: ``s_0 = 0``, ``s_K = 1``."""
    if steps < 1:
        raise ValueError(f"steps: expected at least 1 denoising step, found {steps}")
    k = torch.arange(steps + 1, dtype=torch.float64)
    return 1.0 - shift_sigma(1.0 - k / steps, shift)


def interpolate(data: Tensor, noise: Tensor, s: Tensor) -> Tensor:
    """``(1 - s) noise + s data`` with ``s`` (B,) broadcast over the trailing dims."""
    s = s.view(-1, *([1] * (data.dim() - 1))).to(data.dtype)
    return (1.0 - s) * noise + s * data


def velocity(network_output: Tensor, wan_sign: bool) -> Tensor:
    """The flow velocity (data - noise direction) from the network output."""
    return -network_output if wan_sign else network_output


@dataclasses.dataclass(frozen=True)
class Losses:
    """One training step's losses (scalars as tensors).

    Attributes:
        total: ``action + weight * video``.
        action: Mean squared velocity error over (B, 8, 3).
        video: Mean squared velocity error over the future latent frames only.
    """

    total: Tensor
    action: Tensor
    video: Tensor


def flow_matching_loss(
    model, latents: Tensor, actions: Tensor, ctx_raw: Tensor, generator: torch.Generator, config: MetisConfig
) -> Losses:
    """The joint loss of section 4.1.

    Args:
        model: A :class:`agents.metis.model.MetisModel`.
        latents: (B, C_lat, T', h', w') normalised clean latents of the clip.
        actions: (B, 8, 3) normalised target poses.
        ctx_raw: (B, L + 1, text_dim) context tokens.
        generator: Source of the noise and timesteps (seeded per step for exact resumes).
        config: Shift, sign and loss weight.
    """
    b, dtype = latents.shape[0], latents.dtype
    noise_v = torch.randn(latents.shape, generator=generator, dtype=dtype)
    noise_a = torch.randn(actions.shape, generator=generator, dtype=dtype)
    s_v = sample_flow_time(b, config.train_shift, generator, dtype)
    s_a = sample_flow_time(b, config.train_shift, generator, dtype)  # independent of s_v, as Fast-WAM
    noisy = interpolate(latents, noise_v, s_v)
    noisy[:, :, 0] = latents[:, :, 0]  # the current frame is given, clean
    video_out, action_out = model(noisy, s_v, interpolate(actions, noise_a, s_a), s_a, ctx_raw)
    return joint_loss(video_out, action_out, latents, noise_v, actions, noise_a, config)


def joint_loss(
    video_out: Tensor,
    action_out: Tensor,
    latents: Tensor,
    noise_v: Tensor,
    actions: Tensor,
    noise_a: Tensor,
    config: MetisConfig,
) -> Losses:
    """``L_action + lambda L_video`` from network outputs; latent frame 0 is dropped from the video term."""
    action = (velocity(action_out, config.wan_sign) - (actions - noise_a)).pow(2).mean()
    future_error = velocity(video_out[:, :, 1:], config.wan_sign) - (latents - noise_v)[:, :, 1:]
    video = future_error.pow(2).mean()
    return Losses(action + config.video_loss_weight * video, action, video)
