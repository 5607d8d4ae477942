"""What a walker sees: the typed :class:`~agents.walking.WalkObservation` at one step."""

from __future__ import annotations

import numpy as np

from agents.types import Privileged
from agents.walking import WalkObservation
from metis_eval.env.core import scene_boxes
from metis_eval.sensors.camera import CameraConfig, FrontCamera
from scenarios.scenario import Scenario
from scenarios.types import SIM_DT
from scenarios.walking.samples import to_local_points

WALKER_CAMERA = CameraConfig(width=128, height=128, fov_deg=90.0, mount_x=0.0, mount_z=1.6, pitch_deg=10.0, far=60.0)
"""A phone held at eye height (1.6 m), pitched 10 degrees down, 90 degrees wide."""

HISTORY_STEPS = 20
"""2 s of past positions, one per 0.5 s."""


def walker_camera(scenario: Scenario, config: CameraConfig = WALKER_CAMERA) -> FrontCamera:
    """The front camera of a walking scene (its map texture is built once per scene)."""
    return FrontCamera(scenario.roadmap, config)


def observe(
    scenario: Scenario,
    step: int,
    ego_state: np.ndarray,
    past: np.ndarray,
    camera: FrontCamera | None,
    privileged: bool,
) -> WalkObservation:
    """The observation at log step ``step`` with the walker at ``ego_state``.

    Args:
        scenario: The walking scene.
        step: The log step the world is at (people, vehicles, lights).
        ego_state: (11,) the walker's state (x, y, heading used).
        past: (N, 2) the walker's positions so far, oldest first, the last the current one.
        camera: The scene's camera, or None when the agent does not ask for images.
        privileged: Whether to attach the ground truth (privileged baselines only).
    """
    image = None
    if camera is not None:
        image = camera.render(ego_state, boxes_at(scenario, step))
    picks = past[::-5][::-1][-(HISTORY_STEPS // 5 + 1) :]
    speed = float(np.linalg.norm(past[-1] - past[-2]) / SIM_DT) if len(past) > 1 else 0.0
    return WalkObservation(
        camera=image,
        target=to_local_points(scenario.walk.target[None], ego_state[:3])[0],
        history=to_local_points(picks, ego_state[:3]),
        speed=speed,
        time_s=float((step - scenario.current_index) * SIM_DT),
        scene_id=scenario.id,
        privileged=_privileged(scenario, step, ego_state) if privileged else None,
    )


def boxes_at(scenario: Scenario, step: int):
    """The camera's boxes at log ``step`` (held at the log's last step past its end)."""
    return scene_boxes(scenario, step, scenario.tracks.at(min(step, scenario.num_steps - 1)))


def _privileged(scenario: Scenario, step: int, ego_state: np.ndarray) -> Privileged:
    frames = scenario.tracks.at(min(step, scenario.num_steps - 1))
    return Privileged(scenario, step, ego_state, frames, scenario.ego.states)
