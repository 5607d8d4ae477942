"""The logged human (expert) drive as an agent: the "Human Agent" row of every table.

Where the ego is where the log was (original frames), the plan is the logged future exactly.
Where it is not (a synthetic stage-2 start, or closed loop after the ego drifted), the plan is
the logged future poses as seen from where the ego really is, so it steers back onto the
logged path; that is the only honest meaning of "the human's plan" away from the log.
"""

from __future__ import annotations

import numpy as np

from agents.base import BaseAgent
from agents.types import Observation, Trajectory
from scenarios.geometry import to_local
from scenarios.types import PLAN_POSES


class HumanAgent(BaseAgent):
    """Follows the logged expert drive (privileged: reads the log)."""

    name = "human"
    sensors = frozenset({"privileged"})

    def act(self, observation: Observation) -> Trajectory:
        """The logged poses 0.5 .. 4 s ahead of the current step, in the ego frame."""
        truth = observation.privileged
        if truth is None:
            raise ValueError("the human agent reads the log: it needs the privileged world state")
        idx = truth.step + 5 * np.arange(1, PLAN_POSES + 1)
        log = truth.expert_log
        if truth.step >= len(log):
            raise ValueError(f"{truth.scenario.id}: the log ends at step {len(log) - 1}, before step {truth.step}")
        poses = log[np.minimum(idx, len(log) - 1), :3].copy()
        beyond = idx >= len(log)
        if beyond.any():  # past the end of the log: carry on at the last logged speed and heading
            last = log[-1]
            dt = (idx[beyond] - (len(log) - 1)) * 0.1
            poses[beyond, 0] = last[0] + last[3] * dt * np.cos(last[2])
            poses[beyond, 1] = last[1] + last[3] * dt * np.sin(last[2])
            poses[beyond, 2] = last[2]
        return Trajectory(to_local(poses, truth.ego_state[:3]), {"extrapolated": int(beyond.sum())})
