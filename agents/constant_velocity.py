"""Constant velocity: keep the current speed and heading for 4 s (NAVSIM's sanity baseline)."""

from __future__ import annotations

import numpy as np

from agents.base import BaseAgent
from agents.types import Observation, Trajectory
from scenarios.types import PLAN_DT, PLAN_POSES


class ConstantVelocityAgent(BaseAgent):
    """Straight ahead at the current longitudinal speed."""

    name = "constant_velocity"
    sensors: frozenset[str] = frozenset()

    def act(self, observation: Observation) -> Trajectory:
        """Poses (v t, 0, 0) at t = 0.5 .. 4 s."""
        speed = float(observation.ego_status.velocity[0])
        t = np.arange(1, PLAN_POSES + 1) * PLAN_DT
        return Trajectory(np.stack([speed * t, np.zeros_like(t), np.zeros_like(t)], axis=1))
