"""Temporal ensembling in closed loop: each new plan is blended with the previous one, re-timed.

Extended comfort (EC) compares the plans of two consecutive replanning rounds over their common
3.5 s. A sampled plan that is re-drawn every 0.5 s from a still-uncertain model disagrees with its
predecessor on acceleration and yaw rate even when the scene has not changed, and EC scores that
jitter. Blending the new plan with the previous one (expressed in the current ego frame and moved
0.5 s on), as ACT's temporal ensembling does for robot arms, makes consecutive plans agree by
construction while still letting every round move the plan towards what the model now sees.

It applies only where the agent drives its own consecutive frames (closed loop): in pseudo mode
each frame is planned from a logged state, independently, as NAVSIM plans it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenarios.geometry import to_local, to_world, wrap_angle
from scenarios.types import PLAN_DT

_TIME_TOLERANCE_S = 1e-6


def retime_plan(previous: np.ndarray, pose_then: np.ndarray) -> np.ndarray:
    """The previous plan in the current ego frame at t = 0.5 .. 4.0 s from now.

    Args:
        previous: (8, 3) plan (x, y, heading) made 0.5 s ago, in the ego frame of that moment.
        pose_then: (3,) the ego pose of that moment in the current ego frame (the history's
            pose at -0.5 s).

    Returns:
        (8, 3) float64: the previous plan's poses 2..8 (now 0.5 .. 3.5 s ahead) and a last pose
        extended from its final step at the same velocity and turn rate (the previous plan ends
        3.5 s from now).
    """
    here = to_world(previous, pose_then)  # pose_then is a pose in today's frame, so this is today's frame
    step = to_local(here[-1], here[-2])  # the last 0.5 s step, in the frame of the pose before it
    last = to_world(step, here[-1])
    return np.concatenate([here[1:], last[None]])


def blend_plans(new: np.ndarray, previous: np.ndarray, weight: float) -> np.ndarray:
    """``(1 - weight) new + weight previous`` for (8, 3) plans (headings along the shorter arc)."""
    out = (1.0 - weight) * new + weight * previous
    out[:, 2] = wrap_angle(new[:, 2] + weight * wrap_angle(previous[:, 2] - new[:, 2]))
    return out


@dataclasses.dataclass
class PlanMemory:
    """The last executed plan of every scene the agent drives in closed loop.

    Attributes:
        weight: How much of the previous plan a new one keeps (0: none).
        scenes: Scene id -> (time in s, (8, 3) plan) for scenes reset in closed-loop mode.
    """

    weight: float
    scenes: dict[str, tuple[float, np.ndarray] | None] = dataclasses.field(default_factory=dict)

    def reset(self, scene_id: str, closed_loop: bool) -> None:
        """Forget the scene's plans; remember its next ones only if the agent drives it."""
        self.scenes.pop(scene_id, None)
        if closed_loop and self.weight > 0.0:
            self.scenes[scene_id] = None

    def apply(self, scene_id: str, time_s: float, history: np.ndarray, plan: np.ndarray) -> tuple[np.ndarray, bool]:
        """The plan to execute: blended if the scene's previous plan is exactly one round old.

        Args:
            scene_id: The observation's scene.
            time_s: The observation's scene time in s.
            history: (4, 3) ego poses at -1.5 .. 0 s in the current ego frame.
            plan: (8, 3) the newly sampled plan.

        Returns:
            (the plan to execute, whether it was blended). The executed plan is remembered.
        """
        if scene_id not in self.scenes:
            return plan, False
        last = self.scenes[scene_id]
        blended = last is not None and abs(time_s - last[0] - PLAN_DT) < _TIME_TOLERANCE_S
        if blended:
            plan = blend_plans(plan, retime_plan(last[1], history[-2]), self.weight)
        self.scenes[scene_id] = (time_s, plan)
        return plan, blended
