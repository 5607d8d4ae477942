"""Environment configuration."""

from __future__ import annotations

import dataclasses

from metis_eval.sensors.bev import BevConfig
from metis_eval.sensors.camera import CameraConfig
from metrics.traffic import TRAFFIC_MODES
from scenarios.kinematics import VELOCITY_FITS

MODES = ("pseudo", "closed-loop")
TRAFFIC = TRAFFIC_MODES
REWARDS = ("epdms", "progress", "none")
TERMINATIONS = ("collision", "offroad", "red_light")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """How episodes run.

    Attributes:
        mode: ``closed-loop`` (replan every ``replan_steps``) or ``pseudo`` (one 4 s plan, NAVSIM-style).
        traffic: ``log`` (replay), ``navsim-idm`` (NAVSIM's reactive IDM) or ``reactive`` (this
            project's IDM drivers, which follow their logged route and the lights).
        lqr: The tracker's velocity fit, ``navsim`` (as NAVSIM runs it) or ``corrected``.
        replan_steps: Ticks (0.1 s) each plan is executed for in closed loop (5 = 0.5 s).
        camera: Front camera, or None for no images.
        bev: Bird's-eye raster, or None.
        reward: ``epdms`` (the plan's one-shot EPDMS), ``progress`` (m along the route) or ``none``.
        terminate_on: Events that end a stage early: any of ``collision`` (at fault),
            ``offroad``, ``red_light``.
        events: Detect events every step (needed by ``terminate_on``; off for fastest rollouts).
    """

    mode: str = "closed-loop"
    traffic: str = "log"
    lqr: str = "navsim"
    replan_steps: int = 5
    camera: CameraConfig | None = dataclasses.field(default_factory=CameraConfig)
    bev: BevConfig | None = None
    reward: str = "epdms"
    terminate_on: tuple[str, ...] = ()
    events: bool = True

    def __post_init__(self) -> None:
        for name, value, allowed in (
            ("mode", self.mode, MODES),
            ("traffic", self.traffic, TRAFFIC),
            ("lqr", self.lqr, VELOCITY_FITS),
            ("reward", self.reward, REWARDS),
        ):
            if value not in allowed:
                raise ValueError(f"EnvConfig.{name}: expected one of {allowed}, found {value!r}")
        unknown = set(self.terminate_on) - set(TERMINATIONS)
        if unknown:
            raise ValueError(f"EnvConfig.terminate_on: expected events among {TERMINATIONS}, found {sorted(unknown)}")
        if self.terminate_on and not self.events:
            raise ValueError("EnvConfig.terminate_on needs events=True")
        if not 1 <= self.replan_steps <= 40:
            raise ValueError(f"EnvConfig.replan_steps: expected 1..40 ticks, found {self.replan_steps}")
