"""``metis_eval/CityWalk-v0``: walk a logged walking scene in closed loop, one plan per 0.5 s.

A thin stateful gymnasium shell over the closed-loop walker of
:mod:`metis_eval.walking.evaluate` (the same kinematics, observations and judgement as
``metis-eval score --mode closed-loop``: a walk driven through this environment with the same
plans ends with the same outcome). Example::

    import gymnasium as gym
    import metis_eval  # registers the environment

    env = gym.make("metis_eval/CityWalk-v0", suite="citywalk-mini")
    obs, info = env.reset(options={"scenario": "citywalk-mini-00002-walk_crossing"})
    while True:
        waypoints = my_walker(obs)          # (5, 2) metres, 1..5 s ahead, walker frame
        obs, reward, terminated, truncated, info = env.step(waypoints)
        if terminated or truncated:
            break
    print(info["outcome"])                  # metrics.walking.WalkOutcome

Observation: the front camera at eye height (``camera``), the target and the last 2 s of the
walker's path in its frame (``target``, ``history``), its ``speed``. Reward: metres gained
toward the target over the step. The episode is truncated when the scene's log ends; it never
terminates early (arrival and every safety event are in the final ``info["outcome"]``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.walking import WalkObservation
from metis_eval.env.errors import EpisodeFinishedError, NotResetError
from metis_eval.env.gym_env import resolve_scenario
from metis_eval.walking import evaluate as ev
from metis_eval.walking.observe import HISTORY_STEPS, WALKER_CAMERA, observe, walker_camera
from scenarios.scenario import Scenario
from scenarios.suites import load_suite
from scenarios.types import SIM_DT
from scenarios.walking import samples as smp

WAYPOINT_EXTENT_M = 50.0
EXTENT_M = 10_000.0
"""Bounds of the observation's positions (a scene's crop is a few hundred metres across)."""
HISTORY_POINTS = HISTORY_STEPS // 5 + 1


class CityWalkEnv(gym.Env):
    """Walk the ego through a walking scene, replanning every 0.5 s.

    Args:
        scenario: Default scene (object, ``.mcap`` path or id); default the first of ``suite``.
        suite: Walking suite used when no scenario is given.
        camera: Render the front camera (False: ``camera`` is all zeros, faster).
        privileged: Put the ground truth in ``info["privileged"]`` (for ``walking_planner``).
        data_root: Where generated suites live.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        scenario: Scenario | str | None = None,
        suite: str = "citywalk-mini",
        camera: bool = True,
        privileged: bool = False,
        render_mode: str | None = None,
        data_root: str | None = None,
    ) -> None:
        self.suite, self.data_root, self.default_scenario = suite, data_root, scenario
        self.use_camera, self.privileged, self.render_mode = bool(camera), bool(privileged), render_mode
        size = (WALKER_CAMERA.height, WALKER_CAMERA.width, 3)
        self.observation_space = spaces.Dict(
            {
                "camera": spaces.Box(0, 255, size, np.uint8),
                "target": spaces.Box(-EXTENT_M, EXTENT_M, (2,), np.float64),
                "history": spaces.Box(-EXTENT_M, EXTENT_M, (HISTORY_POINTS, 2), np.float64),
                "speed": spaces.Box(0.0, 100.0, (1,), np.float64),
            }
        )
        self.action_space = spaces.Box(-WAYPOINT_EXTENT_M, WAYPOINT_EXTENT_M, (smp.NUM_WAYPOINTS, 2), np.float32)
        self.scenario: Scenario | None = None
        self._walker: ev.Walker | None = None
        self._plans: list[ev.PlanRecord] = []
        self._camera = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start a walk at the scene's current step. Option: ``scenario``."""
        super().reset(seed=seed)
        options = dict(options or {})
        spec = options.pop("scenario", self.default_scenario)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; known: scenario")
        scenario = self._scenario(spec)
        if scenario.walk is None:
            raise ValueError(f"{scenario.id}: not a walking scene; use metis_eval/LogReplay-v0 to drive it")
        if self.scenario is None or scenario.id != self.scenario.id:
            self._camera = walker_camera(scenario) if self.use_camera else None
        self.scenario, self._walker, self._plans = scenario, ev.Walker(scenario), []
        self._step = scenario.current_index
        return self._observe(), self._info()

    def _scenario(self, spec) -> Scenario:
        if spec is None:
            suite = load_suite(self.suite, self.data_root)
            return suite.load(suite.scene_ids[0])
        return resolve_scenario(spec, self.suite, self.data_root)

    def step(self, action):
        """Follow ``action`` ((5, 2) waypoints) for 0.5 s; returns (obs, reward, terminated, truncated, info)."""
        if self._walker is None:
            raise NotResetError("call reset() before step()")
        last = self.scenario.num_steps - 1
        if self._step >= last:
            raise EpisodeFinishedError("the walk has ended (truncated); call reset()")
        waypoints = np.asarray(action, dtype=np.float64)
        if waypoints.shape != (smp.NUM_WAYPOINTS, 2) or not np.isfinite(waypoints).all():
            raise ValueError(f"action: expected finite (5, 2) waypoints in metres, found shape {waypoints.shape}")
        before = self._distance()
        plan = ev.PlanRecord(self._step, self._walker.pose.copy(), waypoints, False)
        self._plans.append(plan)
        self._step = self._walker.follow(plan, last)
        truncated = self._step >= last
        obs = self._observe()
        info = self._info()
        if truncated:
            info["outcome"] = ev.replay_plans(self.scenario, tuple(self._plans)).outcome
        return obs, before - self._distance(), False, truncated, info

    def _distance(self) -> float:
        return float(np.linalg.norm(self.scenario.walk.target - self._walker.pose[:2]))

    def _observe(self) -> dict[str, Any]:
        obs: WalkObservation = observe(
            self.scenario, self._step, self._walker.pose, np.array(self._walker.past), self._camera, self.privileged
        )
        self._last_observation = obs
        history = obs.history
        if len(history) < HISTORY_POINTS:  # a scene starting with less than 2 s of past
            history = np.vstack([np.repeat(history[:1], HISTORY_POINTS - len(history), axis=0), history])
        camera = obs.camera if obs.camera is not None else np.zeros(self.observation_space["camera"].shape, np.uint8)
        return {"camera": camera, "target": obs.target, "history": history, "speed": np.array([obs.speed])}

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {"scene_id": self.scenario.id, "step": self._step, "time_s": self._last_time()}
        if self.privileged:
            info["privileged"] = self._last_observation.privileged
        return info

    def _last_time(self) -> float:
        return round((self._step - self.scenario.current_index) * SIM_DT, 6)

    def render(self):
        """The front camera at the current step (``rgb_array``)."""
        if self._walker is None:
            raise NotResetError("call reset() before render()")
        return self._last_observation.camera

    @property
    def last_observation(self) -> WalkObservation:
        """The typed observation behind the latest dict observation (for ``agents.walking`` walkers)."""
        return self._last_observation
