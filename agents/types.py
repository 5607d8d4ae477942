"""The boundary between the evaluator and a driver: typed observations in, plans out."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from scenarios.logs import Tracks
from scenarios.scenario import Scenario
from scenarios.types import PLAN_POSES


@dataclasses.dataclass(frozen=True)
class EgoStatus:
    """The ego's own state, as NAVSIM's ``EgoStatus``.

    Attributes:
        velocity: (2,) float64 velocity in the ego frame in m/s.
        acceleration: (2,) float64 acceleration in the ego frame in m/s^2.
        command: Driving command (:class:`scenarios.types.Command` value).
    """

    velocity: np.ndarray
    acceleration: np.ndarray
    command: int


@dataclasses.dataclass(frozen=True)
class Privileged:
    """Ground truth for privileged baselines (the logged human, PDM-Closed); never for learned agents.

    Attributes:
        scenario: The scene's log (map, route, tracks, lights, expert drive).
        step: The log step the world is at.
        ego_state: (11,) the ego's actual state in the world.
        frames: The background agents now (frame 0), with velocities.
        expert_log: (num_steps, 11) the expert's logged drive (the parent's for a synthetic
            stage-2 scene, whose own log ends at its start).
    """

    scenario: Scenario
    step: int
    ego_state: np.ndarray
    frames: Tracks
    expert_log: np.ndarray


@dataclasses.dataclass(frozen=True)
class Observation:
    """What a driver sees at one planning step.

    Attributes:
        camera: (H, W, 3) uint8 front camera, or None if not requested.
        bev: (H, W, C) uint8 bird's-eye raster, or None if not requested.
        ego_status: Velocity, acceleration and command.
        history: (N, 3) float64 recent ego poses (x, y, heading) in the current ego frame,
            oldest first, the last one (0, 0, 0).
        instruction: Text instruction built from the command.
        time_s: Scene time in s (0 at the scene's current time).
        scene_id: The scene (or synthetic variant) being driven.
        privileged: Ground truth, only for agents that declare the ``privileged`` sensor.
    """

    camera: np.ndarray | None
    bev: np.ndarray | None
    ego_status: EgoStatus
    history: np.ndarray
    instruction: str
    time_s: float
    scene_id: str
    privileged: Privileged | None = None


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A plan: 8 poses (x, y, heading) at t = 0.5 .. 4.0 s in the ego frame at planning time.

    Attributes:
        poses: (8, 3) float64.
        info: What the agent wants recorded with the plan (e.g. a best-of-N selection rule).
    """

    poses: np.ndarray
    info: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "poses", np.asarray(self.poses, dtype=np.float64))
        if self.poses.shape != (PLAN_POSES, 3):
            raise ValueError(f"Trajectory.poses: expected shape ({PLAN_POSES}, 3), found {self.poses.shape}")
