"""``metis_eval/LogReplay-v0``: a thin stateful gymnasium shell over :mod:`metis_eval.env.core`.

Example::

    import gymnasium as gym
    import metis_eval  # registers the environment

    env = gym.make("metis_eval/LogReplay-v0", suite="mini")
    obs, info = env.reset(seed=0, options={"scenario": "mini-00003-cut_in", "traffic": "reactive"})
    while True:
        plan = my_planner(obs)                      # (8, 3) poses in the ego frame
        obs, reward, terminated, truncated, info = env.step(plan)
        if terminated or truncated:
            break
"""

from __future__ import annotations

import dataclasses
import string
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from metis_eval.env.errors import EpisodeFinishedError, NotResetError
from metis_eval.sensors.bev import CHANNELS, BevConfig
from metis_eval.sensors.camera import CameraConfig
from scenarios.mcap_io import read_scenario
from scenarios.scenario import Scenario
from scenarios.suites import find_scene, load_suite
from scenarios.types import STAGE_STEPS, SceneKind

PLAN_EXTENT = 150.0  # m; the action space's box (a 4 s plan never needs more)
CHARSET = string.ascii_letters + string.digits + " .,'-"


def resolve_scenario(spec: Scenario | str | Path, suite: str | None = None, root: str | None = None) -> Scenario:
    """A scenario from an object, an ``.mcap`` path or a scene id."""
    if isinstance(spec, Scenario):
        return spec
    text = str(spec)
    if text.endswith(".mcap"):
        return read_scenario(text)
    loaded, scene_id = find_scene(text, root)
    return loaded.load(scene_id)


class LogReplayEnv(gym.Env):
    """Drive the ego through a logged scene, replanning every 0.5 s (or once, in pseudo mode).

    Args:
        scenario: Default scene (object, path or id); default the first scene of ``suite``.
        suite: Suite used when no scenario is given.
        mode: ``closed-loop`` or ``pseudo``.
        traffic: ``log``, ``navsim-idm`` (NAVSIM's reactive IDM) or ``reactive`` (this project's drivers).
        stage: 1 (from the scene's current time) or 2 (from t = 4 s: the expert's state in
            closed loop, stage-2 variant ``variant`` in pseudo mode).
        camera: Front camera settings (None: no camera).
        bev: BEV settings (None: no raster).
        reward: ``epdms``, ``progress`` or ``none``.
        terminate_on: Events ending a stage early (``collision``, ``offroad``, ``red_light``).
        privileged: Put the ground truth in ``info["privileged"]`` (for baselines such as PDM-Closed).
        render_mode: ``rgb_array`` renders the camera.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        scenario: Scenario | str | None = None,
        suite: str = "mini",
        mode: str = "closed-loop",
        traffic: str = "log",
        stage: int = 1,
        camera: CameraConfig | None = CameraConfig(),
        bev: BevConfig | None = None,
        reward: str = "epdms",
        terminate_on: tuple[str, ...] = (),
        privileged: bool = False,
        render_mode: str | None = None,
        data_root: str | None = None,
    ) -> None:
        self.config = EnvConfig(
            mode=mode, traffic=traffic, camera=camera, bev=bev, reward=reward, terminate_on=tuple(terminate_on)
        )
        self.suite, self.data_root = suite, data_root
        self.default_scenario = scenario
        self.default_stage = stage
        self.privileged = privileged
        self.render_mode = render_mode
        self.observation_space = self._observation_space()
        self.action_space = spaces.Box(
            low=np.array([[-PLAN_EXTENT, -PLAN_EXTENT, -2 * np.pi]] * 8, dtype=np.float32),
            high=np.array([[PLAN_EXTENT, PLAN_EXTENT, 2 * np.pi]] * 8, dtype=np.float32),
            dtype=np.float32,
        )
        self.state: core.SimState | None = None
        self._sensors: core.Sensors | None = None
        self._sensor_key = None

    def _observation_space(self) -> spaces.Dict:
        parts: dict[str, spaces.Space] = {
            "ego_status": spaces.Box(-np.inf, np.inf, (4,), np.float32),
            "command": spaces.Discrete(4),
            "history": spaces.Box(-np.inf, np.inf, (len(core.HISTORY_OFFSETS), 3), np.float32),
            "instruction": spaces.Text(max_length=64, min_length=1, charset=CHARSET),
        }
        if self.config.camera is not None:
            parts["camera"] = spaces.Box(0, 255, (self.config.camera.height, self.config.camera.width, 3), np.uint8)
        if self.config.bev is not None:
            parts["bev"] = spaces.Box(0, 255, (self.config.bev.size, self.config.bev.size, len(CHANNELS)), np.uint8)
        return spaces.Dict(parts)

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start a stage. Options: ``scenario``, ``mode``, ``traffic``, ``stage``, ``variant``."""
        super().reset(seed=seed)
        options = dict(options or {})
        config = self.config
        for key in ("mode", "traffic", "reward"):
            if key in options:
                config = dataclasses.replace(config, **{key: options.pop(key)})
        stage = int(options.pop("stage", self.default_stage))
        variant = int(options.pop("variant", 0))
        spec = options.pop("scenario", self.default_scenario)
        if options:
            raise ValueError(
                f"unknown reset option(s) {sorted(options)}; known: scenario, mode, traffic, reward, stage, variant"
            )
        scenario = self._scenario(spec)
        self.state = self._start(scenario, config, stage, variant)
        return self._observe(), self._info(None)

    def _scenario(self, spec) -> Scenario:
        if spec is None:
            suite = load_suite(self.suite, self.data_root)
            return suite.load(suite.scene_ids[0])
        return resolve_scenario(spec, self.suite, self.data_root)

    @staticmethod
    def _start(scenario: Scenario, config: EnvConfig, stage: int, variant: int) -> core.SimState:
        if stage not in (1, 2):
            raise ValueError(f"stage: expected 1 or 2, found {stage}")
        if stage == 1:
            return core.reset(scenario, config)
        if config.mode == "pseudo":
            if not scenario.variants:
                raise ValueError(f"{scenario.id}: stage 2 in pseudo mode needs stage-2 variants; the scene has none")
            synthetic = scenario.stage2_scenario(variant % len(scenario.variants))
            return core.reset(synthetic, config, stage=2, expert_log=scenario.ego.states)
        return core.reset(scenario, config, start=scenario.current_index + STAGE_STEPS, stage=2)

    def step(self, action):
        """Execute one plan; returns (obs, reward, terminated, truncated, info)."""
        if self.state is None:
            raise NotResetError("call reset() before step()")
        if self.state.done:
            raise EpisodeFinishedError("the episode has ended (terminated or truncated); call reset()")
        self.state, info = core.step(self.state, np.asarray(action, dtype=np.float64))
        return self._observe(), float(info.reward), bool(info.terminated), bool(info.truncated), self._info(info)

    def render(self):
        """The front camera at the current step (``rgb_array``)."""
        if self.state is None:
            raise NotResetError("call reset() before render()")
        sensors = self._sensors_for(self.state.scenario)
        if sensors.camera is None:
            return None
        return sensors.camera.render(self.state.ego_state, core.world_boxes(self.state, self.state.agents[-1]))

    # -- helpers ---------------------------------------------------------------------------

    def _sensors_for(self, scenario: Scenario) -> core.Sensors:
        key = (id(scenario.roadmap), self.config.camera, self.config.bev)
        if self._sensor_key != key:
            self._sensors, self._sensor_key = core.Sensors(scenario, self.config), key
        return self._sensors

    def _observe(self) -> dict[str, Any]:
        obs = core.observe(self.state, self._sensors_for(self.state.scenario), privileged=self.privileged)
        self._last_observation = obs
        out = {
            "ego_status": np.concatenate([obs.ego_status.velocity, obs.ego_status.acceleration]).astype(np.float32),
            "command": int(obs.ego_status.command),
            "history": obs.history.astype(np.float32),
            "instruction": obs.instruction,
        }
        if obs.camera is not None:
            out["camera"] = obs.camera
        if obs.bev is not None:
            out["bev"] = obs.bev
        return out

    def _info(self, step_info: core.StepInfo | None) -> dict[str, Any]:
        state = self.state
        info: dict[str, Any] = {
            "scene_id": state.scenario.id,
            "stage": state.stage,
            "step": state.step - state.start,
            "time_s": state.time_s,
            "synthetic": state.scenario.kind is SceneKind.SYNTHETIC,
        }
        if step_info is not None:
            info["subscores"] = step_info.subscores
            info["events"] = step_info.events
        if self.privileged:
            info["privileged"] = self._last_observation.privileged
        return info

    @property
    def last_observation(self):
        """The typed :class:`~agents.types.Observation` behind the latest dict observation."""
        return self._last_observation
