"""Normalisation statistics (z-scores) of ego status, plan poses and latents, and the preprocessing.

Training and inference share these functions, so a camera frame becomes the same tensor in
both (the training builder calls :func:`resize_frames` on the same 128 px renders the
environment produces).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from scenarios.types import PLAN_DT
from scenarios.walking.samples import ARRIVAL_RADIUS_M

NUM_COMMANDS = 4


@dataclasses.dataclass(frozen=True)
class NormStats:
    """Training-set statistics.

    Attributes:
        ego_mean: (4,) mean of (vx, vy, ax, ay) in m/s and m/s^2 (driving), or of (vx, vy,
            target x, target y) in m/s and m (walking, the target in the walker's frame).
        ego_std: (4,) their standard deviations.
        action_mean: (8, 3) mean of the target poses (x m, y m, heading rad) per waypoint
            (driving), or (5, 2) of the waypoints (x m, y m) (walking).
        action_std: Their standard deviations, the same shape.
        latent_mean: (C_lat,) per-channel mean of the codec latents.
        latent_std: (C_lat,) per-channel standard deviation.
    """

    ego_mean: np.ndarray
    ego_std: np.ndarray
    action_mean: np.ndarray
    action_std: np.ndarray
    latent_mean: np.ndarray
    latent_std: np.ndarray

    SHAPES: ClassVar[dict[str, tuple[int, ...]]] = {
        "ego_mean": (4,),
        "ego_std": (4,),
        "action_mean": (8, 3),
        "action_std": (8, 3),
    }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready lists (float64 values round-trip exactly through JSON)."""
        return {f.name: np.asarray(getattr(self, f.name), dtype=np.float64).tolist() for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], source: str, latent_channels: int, action_shape: tuple[int, int] = (8, 3)
    ) -> NormStats:
        """Parse and check shapes (``action_shape``: the config's (num_waypoints, action_channels)).

        Raises:
            ValueError: Naming ``source``, the field, the expected and the found shape.
        """
        actions = {"action_mean": tuple(action_shape), "action_std": tuple(action_shape)}
        shapes = {**cls.SHAPES, **actions, "latent_mean": (latent_channels,), "latent_std": (latent_channels,)}
        values = {}
        for name, shape in shapes.items():
            if name not in data:
                raise ValueError(f"{source}: normalization.{name}: expected a list of shape {shape}, found nothing")
            if not _numbers(data[name], len(shape)):
                raise ValueError(
                    f"{source}: normalization.{name}: expected finite values of shape {shape}, "
                    f"found {_shown(data[name])}"
                )
            arr = np.asarray(data[name], dtype=np.float64)
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                found = arr.shape if arr.shape != shape else "non-finite values"
                raise ValueError(
                    f"{source}: normalization.{name}: expected finite values of shape {shape}, found {found}"
                )
            if name.endswith("std") and np.any(arr <= 0):
                raise ValueError(f"{source}: normalization.{name}: expected positive values, found {arr.min()}")
            values[name] = arr
        return cls(**values)


def _numbers(value: Any, ndim: int) -> bool:
    """Whether ``value`` is nested lists ``ndim`` deep of ints and floats (no bools, strings or nulls)."""
    if ndim == 0:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, (list, tuple)) and all(_numbers(item, ndim - 1) for item in value)


def _shown(value: Any) -> str:
    """``value`` as an error message shows it: a repr cut at 60 characters."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


STD_FLOOR = 1e-3
"""The smallest standard deviation a statistic keeps: a column below it was constant in training."""


def fit_stats(velocity: np.ndarray, acceleration: np.ndarray, poses: np.ndarray, latents: np.ndarray) -> NormStats:
    """Statistics of a training set (stds floored at ``STD_FLOOR`` so constant columns stay finite)."""
    ego = np.concatenate([velocity, acceleration], axis=1).astype(np.float64)
    flat = latents.astype(np.float64).transpose(1, 0, 2, 3, 4).reshape(latents.shape[1], -1)
    return NormStats(
        ego.mean(0),
        np.maximum(ego.std(0), STD_FLOOR),
        poses.astype(np.float64).mean(0),
        np.maximum(poses.astype(np.float64).std(0), STD_FLOOR),
        flat.mean(1),
        np.maximum(flat.std(1), STD_FLOOR),
    )


def resize_frames(images: np.ndarray, height: int, width: int) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, height, width, 3) uint8 by averaging whole blocks of pixels, rounded.

    Plain numpy (no torch threads, so it is safe in forked workers). The camera size must be an
    integer multiple of the model's: the environment's 128 px camera and the tiny preset's 64 px.

    Raises:
        ValueError: Wrong dtype or shape, or a size that is not an integer multiple.
    """
    images = np.asarray(images)
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"images: expected (N, H, W, 3) uint8, found {images.shape} {images.dtype}")
    n, h, w, _ = images.shape
    if (h, w) == (height, width):
        return images
    if h % height or w % width:
        raise ValueError(
            f"images: expected a camera size that is an integer multiple of the model's {height}x{width}, found {h}x{w}"
        )
    fy, fx = h // height, w // width
    blocks = images.reshape(n, height, fy, width, fx, 3).astype(np.float64)
    return np.round(blocks.mean(axis=(2, 4))).astype(np.uint8)


def frames_to_tensor(images: np.ndarray, dtype: torch.dtype = torch.float32) -> Tensor:
    """(..., H, W, 3) uint8 -> (..., 3, H, W) in [-1, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(images)).to(dtype)
    return (x / 127.5 - 1.0).movedim(-1, -3)


def tensor_to_frames(x: Tensor) -> np.ndarray:
    """(..., 3, H, W) in [-1, 1] -> (..., H, W, 3) uint8."""
    return ((x.detach().float().clamp(-1, 1) + 1.0) * 127.5).round().to(torch.uint8).movedim(-3, -1).numpy()


def turning_acceleration(velocity: np.ndarray, history: np.ndarray) -> float:
    """The centripetal acceleration in m/s^2 (positive: turning left) from speed and recent poses.

    Args:
        velocity: (2,) ego-frame velocity in m/s.
        history: (N, 3) recent ego poses in the current ego frame, 0.5 s apart, the last (0, 0, 0).

    Returns:
        vx times the yaw rate over the last 0.5 s, (0 - heading 0.5 s ago) / 0.5 s. The training
        builder gives every sample this value from the log, and the agent from the observation's
        history, so the model reads one quantity in training, pseudo mode and closed loop. On logged
        drives it follows the logged lateral acceleration (first 100 navtest scenes: a mean
        absolute difference of 0.10 m/s^2 over all states, 0.29 where the logged one exceeds
        1 m/s^2, the past half second lagging the present), and it is defined the same way for
        a simulated state, whose own lateral acceleration NAVSIM leaves at 0.
    """
    if len(history) < 2:
        return 0.0
    return centripetal_acceleration(float(velocity[0]), float(history[-2, 2]))


def centripetal_acceleration(speed: float, heading_before: float) -> float:
    """``speed`` (m/s) times the yaw rate from ``heading_before``, the heading 0.5 s ago in rad in the frame of now."""
    return speed * (-heading_before / PLAN_DT)  # this order: the arithmetic the first v3 data used


def _zscored_ego(values: np.ndarray, stats: NormStats) -> np.ndarray:
    """(B, 4) ego columns z-scored by ``stats``; a column constant in training (std at ``STD_FLOOR``) is 0.

    The model never saw such a column vary, so 0 (its training value) is the only input it knows:
    divided by the floor, a real log's few cm/s of lateral velocity (exactly 0 in every generated
    drive) read as 40 standard deviations and sent a plan hundreds of metres away.
    """
    motion = (values - stats.ego_mean) / stats.ego_std
    return np.where(stats.ego_std <= STD_FLOOR, 0.0, motion)


def ego_vector(velocity: np.ndarray, acceleration: np.ndarray, command: np.ndarray, stats: NormStats) -> np.ndarray:
    """(B, 8) model ego input: command one-hot (4), then z-scored velocity (2) and acceleration (2).

    The order (command, velocity, acceleration) is FastWAM_navsim's and is frozen here. A column
    constant in training enters as 0 (``_zscored_ego``).
    """
    command = np.asarray(command, dtype=np.int64)
    if np.any((command < 0) | (command >= NUM_COMMANDS)):
        raise ValueError(f"command: expected values in 0..{NUM_COMMANDS - 1}, found {np.unique(command).tolist()}")
    onehot = np.eye(NUM_COMMANDS)[command]
    motion = _zscored_ego(np.concatenate([velocity, acceleration], axis=-1), stats)
    return np.concatenate([onehot, motion], axis=-1)


WALK_DISTANCE_SCALE_M = 20.0
"""Walking: the target's distance enters as min(d, 20 m) / 20 m."""


def walk_vector(velocity: np.ndarray, target: np.ndarray, stats: NormStats) -> np.ndarray:
    """(B, 8) model ego input of a walker.

    The target's bearing (cos, sin), its clipped distance, a "within the arrival radius" flag,
    then the z-scored velocity (2) and target (2), both in the walker's frame.

    The bearing and distance let the network steer by the target even far outside the training
    set's spread of target positions, where z-scores alone would be extrapolated.
    """
    target = np.asarray(target, dtype=np.float64)
    distance = np.linalg.norm(target, axis=-1)
    bearing = np.arctan2(target[..., 1], target[..., 0])
    head = np.stack(
        [
            np.cos(bearing),
            np.sin(bearing),
            np.minimum(distance, WALK_DISTANCE_SCALE_M) / WALK_DISTANCE_SCALE_M,
            (distance <= ARRIVAL_RADIUS_M).astype(np.float64),
        ],
        axis=-1,
    )
    motion = _zscored_ego(np.concatenate([velocity, target], axis=-1), stats)
    return np.concatenate([head, motion], axis=-1)


def normalize_actions(poses: np.ndarray, stats: NormStats) -> np.ndarray:
    """(B, 8, 3) poses (or (B, 5, 2) waypoints) -> z-scores."""
    return (np.asarray(poses, dtype=np.float64) - stats.action_mean) / stats.action_std


def denormalize_actions(actions: np.ndarray, stats: NormStats) -> np.ndarray:
    """(B, 8, 3) z-scores -> poses (x, y, heading) in the ego frame (or (B, 5, 2) waypoints)."""
    return np.asarray(actions, dtype=np.float64) * stats.action_std + stats.action_mean


def normalize_latents(latents: Tensor, stats: NormStats) -> Tensor:
    """(B, C, T, h, w) codec latents -> per-channel z-scores."""
    mean = torch.as_tensor(stats.latent_mean, dtype=latents.dtype).view(1, -1, 1, 1, 1)
    std = torch.as_tensor(stats.latent_std, dtype=latents.dtype).view(1, -1, 1, 1, 1)
    return (latents - mean) / std


def denormalize_latents(latents: Tensor, stats: NormStats) -> Tensor:
    """Inverse of :func:`normalize_latents`."""
    mean = torch.as_tensor(stats.latent_mean, dtype=latents.dtype).view(1, -1, 1, 1, 1)
    std = torch.as_tensor(stats.latent_std, dtype=latents.dtype).view(1, -1, 1, 1, 1)
    return latents * std + mean
