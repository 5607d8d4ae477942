"""The ``metis_walk`` agent: a walking Metis checkpoint (task ``walk``), action-only inference.

The same MoT as the driving agent: the video expert encodes the walker's current front frame,
and the action expert denoises CityWalker's 5 waypoints (x, y), 1 s apart, conditioned on the
target through the ego token (:func:`agents.metis.normalization.walk_vector`). Best-of-N by
medoid, noise per (seed, scene) as the driving agent draws it.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from agents.metis.checkpoint import load_checkpoint
from agents.metis.device import resolve_device, resolve_dtype
from agents.metis.sampling import medoid
from agents.metis.train import WALK_INSTRUCTION
from agents.walking import BaseWalkAgent, WalkObservation, WalkPlan
from scenarios.walking import samples as smp

DEFAULT_WALK_CHECKPOINT = Path(__file__).resolve().parent / "walk"
HISTORY_DT_S = 0.5
"""Seconds between the observation's history points (the velocity input is their last difference)."""


def walk_inputs(observation: WalkObservation) -> tuple[np.ndarray, np.ndarray]:
    """(velocity (2,), target (2,)): the walker-frame velocity from the last 0.5 s and the target.

    Training (:mod:`metis_eval.training.walk_data`) builds its inputs with this function from the
    same observations, so the model sees the same numbers in both.
    """
    history = np.asarray(observation.history, dtype=np.float64)
    velocity = (history[-1] - history[-2]) / HISTORY_DT_S if len(history) > 1 else np.zeros(2)
    return velocity, np.asarray(observation.target, dtype=np.float64)


class MetisWalkAgent(BaseWalkAgent):
    """Walks with a walking Metis checkpoint.

    Args:
        checkpoint: Checkpoint directory (default: the shipped walking checkpoint).
        steps: Euler denoising steps.
        num_samples: Waypoint sets sampled per observation; the medoid is answered.
        seed: Noise seed (the noise depends only on (seed, scene)).
        micro_batch: Observations per model call, the last group padded (a fixed shape keeps a
            plan independent of how many observations share the call). The default 1 costs
            nothing in closed loop, where every call plans one walker (padding to 8 made it
            8 times slower), and about the same in open loop.
        device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``.
        dtype: ``auto``, ``float32``, ``bfloat16`` or ``float16``.
    """

    name = "metis_walk"
    sensors = frozenset({"camera"})

    def __init__(
        self,
        checkpoint: str | os.PathLike | None = None,
        steps: int = 5,
        num_samples: int = 8,
        seed: int = 0,
        micro_batch: int = 1,
        device: str = "cpu",
        dtype: str = "float32",
    ) -> None:
        if int(steps) < 1 or int(num_samples) < 1 or int(micro_batch) < 0:
            raise ValueError(
                f"metis_walk: steps and num_samples must be at least 1 and micro_batch at least 0, "
                f"found {steps}, {num_samples}, {micro_batch}"
            )
        self.device = resolve_device(device, option="metis_walk: device", kinds=("cpu", "cuda"))
        self.checkpoint = str(checkpoint if checkpoint is not None else DEFAULT_WALK_CHECKPOINT)
        self.policy = load_checkpoint(self.checkpoint, device=self.device)
        self.policy.compute_dtype = resolve_dtype(dtype, self.device, option="metis_walk: dtype")
        if self.policy.config.task != "walk":
            raise ValueError(
                f"{self.checkpoint}: a {self.policy.config.task!r} checkpoint; metis_walk needs one trained "
                "on a walking suite (metis-eval train --suite citywalk-train)"
            )
        self.steps, self.num_samples, self.seed = int(steps), int(num_samples), int(seed)
        self.micro_batch = int(micro_batch)

    @property
    def checkpoint_sha256(self) -> str:
        """The weights' sha256."""
        return self.policy.sha256

    def act(self, observation: WalkObservation) -> WalkPlan:
        """One plan."""
        return self.act_batch([observation])[0]

    def act_batch(self, observations: Sequence[WalkObservation]) -> list[WalkPlan]:
        """Plans for many observations, one model call per denoising step per micro-batch."""
        for obs in observations:
            if obs.camera is None:
                raise ValueError(f"{obs.scene_id}: metis_walk needs the front camera; the observation has none")
        size = self.micro_batch or len(observations)
        plans: list[WalkPlan] = []
        for start in range(0, len(observations), size):
            group = list(observations[start : start + size])
            plans += self._plan_group(group + [group[-1]] * (size - len(group)))[: len(group)]
        return plans

    def _noise(self, observation: WalkObservation) -> torch.Tensor:
        generator = torch.Generator().manual_seed(zlib.crc32(f"{self.seed}|{observation.scene_id}".encode()))
        shape = (self.num_samples, self.policy.config.num_waypoints, self.policy.config.action_channels)
        return torch.randn(*shape, generator=generator, dtype=torch.float64)

    def _plan_group(self, observations: list[WalkObservation]) -> list[WalkPlan]:
        policy = self.policy
        current = policy.encode_current(np.stack([o.camera for o in observations]))
        velocity, target = (np.stack(v) for v in zip(*(walk_inputs(o) for o in observations), strict=True))
        ctx = policy.walk_context(velocity, target, [WALK_INSTRUCTION] * len(observations))
        noise = torch.stack([self._noise(o) for o in observations])
        out = policy.plan(current, ctx, noise, self.steps)
        plans = []
        for i, obs in enumerate(observations):
            candidates = out.poses[i]
            waypoints = candidates[medoid(candidates) if self.num_samples > 1 else 0]
            arrived = float(np.linalg.norm(obs.target)) <= smp.ARRIVAL_RADIUS_M
            plans.append(WalkPlan(np.asarray(waypoints, dtype=np.float64), arrived))
        return plans
