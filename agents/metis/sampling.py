"""Inference: action-only sampling with the cached current frame, with-video sampling, best-of-N.

Action-only (section 4.2): the video expert runs once per plan on the current frame's tokens and
keeps every layer's keys and values; each of the K Euler steps then runs only the action expert,
whose 8 tokens attend ``[K_c ; k_a]``. Future video is never created. With-video denoises the
future latent frames and the actions together under the same mask; the current frame is still
cached. ``cache=False`` recomputes the current frame at every step (for the latency benchmark).

The samplers run wherever their inputs are: every tensor they create (the flow times) is made on
the device of the noise, and the schedule's step sizes are Python floats.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from agents.metis.flow import schedule, velocity
from agents.metis.model import CurrentFrameCache, MetisModel

SELECTIONS = ("medoid", "oracle_ade", "oracle_pdm")
"""Best-of-N rules. ``medoid`` (default) is the sample closest on average (ADE) to the others,
a consensus that needs nothing but the samples. The oracle rules read the ground truth, so they
are upper bounds and every output that uses them is labelled as an oracle: ``oracle_ade`` picks
the sample closest to the logged expert's plan; ``oracle_pdm`` the sample with the highest EPDMS
(without EC, no human filter) scored against the log from the ego's actual state, as NAVSIM's
metric cache would score it (:func:`metrics.oracle.candidate_epdms`)."""

ORACLE_SELECTIONS = frozenset({"oracle_ade", "oracle_pdm"})
"""The rules that read privileged ground truth (the agent then asks for the ``privileged`` sensor)."""


def _require_action_only(model: MetisModel) -> None:
    if model.config.mask == "joint":
        raise ValueError(
            "mask 'joint' lets the actions attend future video, so action-only inference is undefined "
            "for this model; sample with with_video=True"
        )


@torch.no_grad()
def sample_actions(
    model: MetisModel, current: Tensor, ctx_raw: Tensor, noise: Tensor, steps: int, *, cache: bool = True
) -> Tensor:
    """Denoise actions from ``noise``.

    Args:
        model: The MoT.
        current: (B, C_lat, 1, h', w') normalised current-frame latent.
        ctx_raw: (B, L + 1, text_dim) context.
        noise: (B * N, 8, 3) initial noise; N samples per observation, grouped by observation.
        steps: Euler steps K.
        cache: Reuse the current frame's keys and values across steps.

    Returns:
        (B * N, 8, 3) normalised actions.
    """
    _require_action_only(model)
    repeats = noise.shape[0] // current.shape[0]
    times = schedule(steps, model.config.infer_shift)
    kv = model.prefill(current, ctx_raw).repeat(repeats) if cache else None
    actions = noise
    for k in range(steps):
        frame = kv if kv is not None else model.prefill(current, ctx_raw).repeat(repeats)
        s = torch.full((actions.shape[0],), float(times[k]), dtype=actions.dtype, device=actions.device)
        out = model.action_output(frame, actions, s)
        actions = actions + float(times[k + 1] - times[k]) * velocity(out, model.config.wan_sign)
    return actions


@torch.no_grad()
def sample_with_video(
    model: MetisModel,
    current: Tensor,
    ctx_raw: Tensor,
    noise: Tensor,
    video_noise: Tensor,
    steps: int,
    *,
    cache: bool = True,
) -> tuple[Tensor, Tensor]:
    """Denoise the future latent frames and the actions together.

    Args:
        video_noise: (B * N, C_lat, T' - 1, h', w') initial noise of the future latents.

    Returns:
        ((B * N, 8, 3) normalised actions, (B * N, C_lat, T' - 1, h', w') normalised future latents).
    """
    repeats = noise.shape[0] // current.shape[0]
    times = schedule(steps, model.config.infer_shift)
    kv: CurrentFrameCache | None = model.prefill(current, ctx_raw).repeat(repeats) if cache else None
    actions, future = noise, video_noise
    for k in range(steps):
        frame = kv if kv is not None else model.prefill(current, ctx_raw).repeat(repeats)
        s = torch.full((actions.shape[0],), float(times[k]), dtype=actions.dtype, device=actions.device)
        video_out, action_out = model.joint_output(frame, future, s, actions, s)
        ds = float(times[k + 1] - times[k])
        actions = actions + ds * velocity(action_out, model.config.wan_sign)
        future = future + ds * velocity(video_out, model.config.wan_sign)
    return actions, future


def medoid(candidates: np.ndarray) -> int:
    """Index of the (N, 8, 3) (or (N, 5, 2)) candidate with the smallest mean ADE to the others (ties: lowest)."""
    xy = candidates[:, :, :2]
    distance = np.linalg.norm(xy[:, None] - xy[None], axis=-1).mean(axis=-1)
    return int(np.argmin(distance.sum(axis=1)))


def oracle_ade(candidates: np.ndarray, reference: np.ndarray) -> int:
    """Index of the candidate closest (ADE) to ``reference`` (8, 3): an oracle."""
    return int(np.argmin(np.linalg.norm(candidates[:, :, :2] - reference[None, :, :2], axis=-1).mean(axis=1)))
