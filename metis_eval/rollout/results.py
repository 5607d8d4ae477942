"""What a rollout returns and publishes: options, typed stage and scene results, step events."""

from __future__ import annotations

import dataclasses
import math
import traceback
from typing import Any, Protocol

from agents.base import Agent
from agents.types import Observation, Trajectory
from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from metis_eval.sensors.bev import BevConfig
from metis_eval.sensors.camera import CameraConfig
from metrics.scoring import PROTOCOLS, FrameScore, ScoringOptions
from scenarios.scenario import Scenario

OUTCOMES = ("scored", "agent_error", "timeout", "data_error", "sim_error")
HEADLINE = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")


MAX_STEP_TIMEOUT_S = 86400.0
"""The longest step timeout a run takes, in seconds (one day).

A planning call that needs longer is a hang, not a plan; and a worker arms its deadline with
``signal.setitimer``, which overflows on huge values (``1e300`` failed every scene's ``reset``
with ``OverflowError`` instead of being refused).
"""


def check_step_timeout(seconds: float, field: str = "step_timeout") -> None:
    """Refuse a step timeout that is not finite, not positive or above :data:`MAX_STEP_TIMEOUT_S`.

    Args:
        seconds: The timeout given.
        field: How the message names it.

    Raises:
        ValueError: Naming the field, what was expected and what was found.
    """
    # A worker that never times out could never be ended from outside either.
    if not (math.isfinite(seconds) and 0 < seconds <= MAX_STEP_TIMEOUT_S):
        raise ValueError(
            f"{field}: expected finite seconds > 0 and at most {MAX_STEP_TIMEOUT_S:g} (one day), found {seconds}"
        )


@dataclasses.dataclass(frozen=True)
class RolloutOptions:
    """How scenes are driven and scored.

    Attributes:
        mode: ``pseudo`` or ``closed-loop``.
        traffic: ``log``, ``navsim-idm`` (NAVSIM's reactive IDM) or ``reactive`` (this
            project's drivers). Closed-loop stage 2 always reacts: it continues a reactive
            stage 1's traffic, or starts ``reactive`` after a log-replay stage 1.
        protocol: Pseudo mode's NAVSIM protocol: ``two-stage`` (navhard's ``run_pdm_score.py``)
            or ``one-stage`` (navtest's ``run_pdm_score_one_stage.py``). Closed loop always
            drives two stages.
        human_filter: ``post_fix``, ``pre_fix`` or ``off``.
        lqr: The tracker's velocity fit: ``navsim`` (as NAVSIM runs) or ``corrected``.
        camera: Camera settings for agents that ask for images.
        bev: BEV settings for agents that ask for a raster.
        batch_size: Scenes stepped in lockstep (one ``act_batch`` per step).
        step_scores: Also score every closed-loop plan one-shot from where it was issued (the
            per-step sub-scores and reward recordings then show). Diagnostics only: no scene or
            stage score reads them, so they are off by default and can be computed afterwards
            from a recording (``metis-eval replay FILE --step-scores``).
        step_timeout: Seconds one planning call may take; past it the scenes of that call end
            with outcome ``timeout`` (None: no limit). Enforced with SIGALRM, so only in the main
            thread, and a call stuck inside C code is interrupted when it returns to Python.
    """

    mode: str = "closed-loop"
    traffic: str = "log"
    protocol: str = "two-stage"
    human_filter: str = "post_fix"
    lqr: str = "navsim"
    camera: CameraConfig = CameraConfig()
    bev: BevConfig = BevConfig()
    batch_size: int = 1
    step_scores: bool = False
    step_timeout: float | None = None

    def __post_init__(self) -> None:
        EnvConfig(mode=self.mode, traffic=self.traffic, lqr=self.lqr)  # validates them
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"RolloutOptions.protocol: expected one of {PROTOCOLS}, found {self.protocol!r}")
        if self.mode == "closed-loop" and self.protocol != "two-stage":
            raise ValueError("RolloutOptions.protocol: closed loop always drives two stages; use protocol='two-stage'")
        if self.batch_size < 1:
            raise ValueError(f"RolloutOptions.batch_size: expected >= 1, found {self.batch_size}")
        if self.step_timeout is not None:
            check_step_timeout(self.step_timeout, "RolloutOptions.step_timeout")

    @property
    def scoring(self) -> ScoringOptions:
        """Scoring options for the metrics package."""
        return ScoringOptions.for_traffic(self.traffic, human_filter=self.human_filter, lqr=self.lqr)


@dataclasses.dataclass(frozen=True)
class StageResult:
    """One stage of a scene.

    Attributes:
        stage: 1 or 2.
        epdms: Stage EPDMS.
        pdms: Stage PDMS.
        subscores: Stage sub-scores (after the filter).
    """

    stage: int
    epdms: float
    pdms: float
    subscores: dict[str, float]


@dataclasses.dataclass(frozen=True)
class SceneResult:
    """A scene's typed outcome and scores. Anything but ``scored`` counts as 0 everywhere.

    Attributes:
        scene_id: Scene id.
        scenario_type: Its type tag.
        mode: ``pseudo`` or ``closed-loop``.
        traffic: The traffic mode.
        protocol: ``one-stage`` or ``two-stage``.
        outcome: One of ``OUTCOMES``.
        error: What went wrong (empty when scored).
        epdms: Scene EPDMS (pseudo: the t0 frame's for one-stage, the combined score for
            two-stage; closed loop: stage 1 x stage 2).
        pdms: Scene PDMS (v1, stage 1 at t0 in pseudo mode; stage-1 PDMS in closed loop).
        subscores: Headline sub-scores (stage 1).
        stages: Per-stage results.
        wall_s: Seconds spent on the scene.
        detail: The full scoring object (``TwoStageScore`` or the two ``StageScore``; a walk's
            ``OpenLoopScene`` or ``ClosedLoopWalk``).
        task: ``drive`` or ``walk``.
        details: A walk's samples or outcome as JSON data (its row keeps them; empty for driving).
    """

    scene_id: str
    scenario_type: str
    mode: str
    traffic: str
    outcome: str
    error: str
    epdms: float
    pdms: float
    subscores: dict[str, float]
    stages: tuple[StageResult, ...]
    wall_s: float
    detail: Any = None
    protocol: str = "two-stage"
    task: str = "drive"
    details: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def scored(self) -> bool:
        """Whether the scene has real scores."""
        return self.outcome == "scored"


def failed(
    scenario: Scenario | None, scene_id: str, options: RolloutOptions, outcome: str, error: str, wall_s: float = 0.0
) -> SceneResult:
    """A scene that did not score: every number is 0 and the error is kept."""
    if outcome not in OUTCOMES[1:]:
        raise ValueError(f"failed outcome must be one of {OUTCOMES[1:]}, got {outcome!r}")
    kind = scenario.scenario_type.value if scenario is not None else "unknown"
    zeros = dict.fromkeys(HEADLINE, 0.0)
    return SceneResult(
        scene_id,
        kind,
        options.mode,
        options.traffic,
        outcome,
        error,
        0.0,
        0.0,
        zeros,
        (),
        wall_s,
        None,
        options.protocol,
    )


class RolloutSubscriber(Protocol):
    """Receives the rollout's events (a recorder, a logger, a progress bar)."""

    def on_scene_start(self, scenario: Scenario, options: RolloutOptions, agent: Agent) -> None:
        """A scene begins."""

    def on_step(self, event: StepEvent) -> None:
        """The agent planned and the world moved (closed loop) or a frame was scored (pseudo)."""

    def on_scene_end(self, result: SceneResult) -> None:
        """A scene ended with its result."""


@dataclasses.dataclass(frozen=True)
class StepEvent:
    """One planning step.

    Attributes:
        scene_id: The original scene.
        stage: 1 or 2.
        key: Frame key in pseudo mode (``orig``, ``s2/0``, ...), the step index in closed loop.
        observation: What the agent saw.
        plan: What it returned.
        state: The world after the step (closed loop) or at the frame (pseudo).
        info: The step's reward, sub-scores and events (closed loop).
        frame: The frame's score (pseudo).
    """

    scene_id: str
    stage: int
    key: str
    observation: Observation
    plan: Trajectory
    state: core.SimState
    info: core.StepInfo | None = None
    frame: FrameScore | None = None


def describe(err: BaseException) -> str:
    """An error as one line: type, message and where it was raised."""
    where = traceback.extract_tb(err.__traceback__)[-1] if err.__traceback__ else None
    place = f" at {where.filename.rsplit('/', 1)[-1]}:{where.lineno}" if where else ""
    return f"{type(err).__name__}: {err}{place}"
