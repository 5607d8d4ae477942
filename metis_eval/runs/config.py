"""What a scoring run is: the agent, its options, the suite and the mode (a hashable config)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Any

from metis_eval import __version__
from metis_eval.env.config import MODES, TRAFFIC
from metis_eval.rollout.results import MAX_STEP_TIMEOUT_S as MAX_STEP_TIMEOUT_S  # re-exported
from metis_eval.rollout.results import check_step_timeout
from metrics.scoring import PROTOCOLS
from scenarios.kinematics import VELOCITY_FITS
from scenarios.suites import suite_defaults, suite_task

BACKENDS = ("local", "ray")
WALK_MODES = ("open-loop", "closed-loop")


def parse_option(text: str) -> tuple[str, str]:
    """``key=value`` -> (key, the value's text).

    The text is typed by the agent, not here: ``AgentInfo.check`` converts it to the type of the
    constructor's keyword (so ``1`` is an int for ``steps`` and true for ``with_video``).

    Raises:
        ValueError: If there is no ``=`` or the key is empty.
    """
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"agent option {text!r}: expected KEY=VALUE")
    return key.strip(), raw


@dataclasses.dataclass(frozen=True)
class ScoreConfig:
    """One agent on one suite in one mode.

    Attributes:
        agent: Registry name or ``file.py:Class``.
        checkpoint: Checkpoint directory for learned agents (passed as ``checkpoint=``).
        agent_options: Keyword options for the agent.
        suite: Suite name.
        root: Where suites live (default: the usual lookup).
        mode: ``pseudo`` or ``closed-loop``.
        traffic: ``log``, ``navsim-idm`` or ``reactive``; None: the suite's default.
        protocol: ``one-stage`` or ``two-stage`` (pseudo mode); None: the suite's default in pseudo
            mode, ``two-stage`` in closed loop (which always drives both stages).
        lqr: The tracker's velocity fit, ``navsim`` (as NAVSIM runs it) or ``corrected``.
        human_filter: ``post_fix``, ``pre_fix`` or ``off``.
        num_scenes: Score only the first N scenes of the suite (None: all).
        record: Write an MCAP per scene.
        step_scores: Score every closed-loop plan one-shot too (recordings show it; no scored
            number depends on it, so it is not part of the config hash).
        camera_every: Camera frame every N plans in recordings.
        step_timeout: Seconds an agent may take for one planning call before its scenes time out
            (finite, above 0 and at most :data:`MAX_STEP_TIMEOUT_S`).
    """

    agent: str
    suite: str = "mini"
    mode: str = "closed-loop"
    traffic: str | None = None
    protocol: str | None = None
    lqr: str = "navsim"
    checkpoint: str | None = None
    agent_options: tuple[tuple[str, Any], ...] = ()
    root: str | None = None
    human_filter: str = "post_fix"
    num_scenes: int | None = None
    record: bool = True
    step_scores: bool = False
    camera_every: int = 1
    step_timeout: float = 600.0

    def __post_init__(self) -> None:
        if self.task == "walk":
            self._walking()
            return
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, found {self.mode!r}")
        protocol, traffic = suite_defaults(self.suite, self.root)
        if self.mode == "closed-loop":
            protocol = "two-stage"
            if self.protocol not in (None, "two-stage"):
                raise ValueError(f"protocol: closed loop always drives two stages, found {self.protocol!r}")
        # Frozen: the defaults are resolved once, so the config hash names what really ran.
        object.__setattr__(self, "protocol", self.protocol or protocol)
        object.__setattr__(self, "traffic", self.traffic or traffic)
        if self.traffic not in TRAFFIC:
            raise ValueError(f"traffic: expected one of {TRAFFIC}, found {self.traffic!r}")
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol: expected one of {PROTOCOLS}, found {self.protocol!r}")
        if self.lqr not in VELOCITY_FITS:
            raise ValueError(f"lqr: expected one of {VELOCITY_FITS}, found {self.lqr!r}")
        if self.num_scenes is not None and self.num_scenes < 1:
            raise ValueError(f"num_scenes: expected at least 1, found {self.num_scenes}")
        check_step_timeout(self.step_timeout)

    @property
    def task(self) -> str:
        """``drive`` or ``walk``: what the suite's scenes ask of the agent."""
        return suite_task(self.suite)

    def _walking(self) -> None:
        """A walking run: open loop (``pseudo`` is its other name) or closed loop; no traffic or protocol."""
        mode = "open-loop" if self.mode == "pseudo" else self.mode
        if mode not in WALK_MODES:
            expected = " or ".join(WALK_MODES)
            raise ValueError(f"mode: walking suites are scored {expected} (or 'pseudo'), not {self.mode!r}")
        for name in ("traffic", "protocol"):
            if getattr(self, name) not in (None, "log" if name == "traffic" else "one-stage"):
                raise ValueError(f"{name}: walking suites have none (people and vehicles replay their log)")
        object.__setattr__(self, "mode", mode)
        object.__setattr__(self, "traffic", "log")
        object.__setattr__(self, "protocol", "one-stage")
        if self.num_scenes is not None and self.num_scenes < 1:
            raise ValueError(f"num_scenes: expected at least 1, found {self.num_scenes}")
        check_step_timeout(self.step_timeout)

    @property
    def label(self) -> str:
        """How tables name what was run: mode, protocol (pseudo) and traffic."""
        if self.task == "walk":
            return self.mode.replace("-", " ")
        how = f"pseudo, {self.protocol}" if self.mode == "pseudo" else "closed loop"
        lqr = "" if self.lqr == "navsim" else f", {self.lqr} LQR"
        return f"{how}, {self.traffic} traffic{lqr}"

    @property
    def options(self) -> dict[str, Any]:
        """Keyword arguments for ``make_agent`` (checkpoint included)."""
        out = dict(self.agent_options)
        if self.checkpoint is not None:
            out["checkpoint"] = self.checkpoint
        return out

    def identity(self, checkpoint_sha256: str, scenes_sha256: str = "") -> dict[str, Any]:
        """What determines the scores (workers, batch size and backend do not).

        Args:
            checkpoint_sha256: The agent's weights digest.
            scenes_sha256: :func:`scenes_digest` of the scenes run (their content hashes), so a
                regenerated or edited suite never reuses another suite's rows.
        """
        return {
            "root": str(Path(self.root).resolve()) if self.root is not None else None,
            "scenes_sha256": scenes_sha256,
            "agent": self.agent,
            "agent_options": {k: v for k, v in sorted(self.agent_options)},
            "checkpoint_sha256": checkpoint_sha256,
            "suite": self.suite,
            "mode": self.mode,
            "traffic": self.traffic,
            "protocol": self.protocol,
            "lqr": self.lqr,
            "human_filter": self.human_filter,
            "evaluator_version": __version__,
        }

    def config_hash(self, checkpoint_sha256: str, scenes_sha256: str = "") -> str:
        """sha256 of :meth:`identity` (rows of the results store are keyed by it)."""
        text = json.dumps(self.identity(checkpoint_sha256, scenes_sha256), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def to_dict(self) -> dict[str, Any]:
        """JSON data."""
        data = dataclasses.asdict(self)
        data["agent_options"] = dict(self.agent_options)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ScoreConfig:
        """From :meth:`to_dict`'s output."""
        data = dict(data)
        data["agent_options"] = tuple(sorted(dict(data.get("agent_options", {})).items()))
        return cls(**data)


@dataclasses.dataclass(frozen=True)
class Execution:
    """How a run executes (never changes its scores).

    Attributes:
        workers: Processes (local) or actors (Ray).
        batch_size: Scenes stepped in lockstep per worker (one ``act_batch`` per step).
        backend: ``local`` or ``ray``.
        address: Ray cluster address (None: start a local Ray).
        threads: torch/BLAS threads per worker.
        isolate: Run scenes in worker processes even with one worker, so an agent that crashes
            its process costs only its scenes (the CLI always isolates). False runs in the
            calling process: faster to start, but a crash takes the caller with it.
        gpus_per_worker: GPUs each Ray actor requests (``num_gpus``; fractions share a GPU, so
            0.5 puts two workers on each). Ray sets the actor's ``CUDA_VISIBLE_DEVICES``, which
            its worker process inherits. 0: none requested. The local backend places workers on
            the visible GPUs by itself (see :mod:`metis_eval.runs.pool`) and takes only 0.
    """

    workers: int = 1
    batch_size: int = 8
    backend: str = "local"
    address: str | None = None
    threads: int = 1
    isolate: bool = True
    gpus_per_worker: float = 0.0

    def __post_init__(self) -> None:
        if self.workers < 1 or self.batch_size < 1 or self.threads < 1:
            raise ValueError(
                f"workers, batch_size and threads must be at least 1, found {self.workers}, "
                f"{self.batch_size}, {self.threads}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, found {self.backend!r}")
        self._check_gpus()

    def _check_gpus(self) -> None:
        gpus = self.gpus_per_worker
        if not (math.isfinite(gpus) and gpus >= 0):
            raise ValueError(f"gpus_per_worker: expected a finite number >= 0, found {gpus}")
        if gpus > 1 and gpus != int(gpus):  # Ray shares a GPU only in fractions of one
            raise ValueError(f"gpus_per_worker: above 1 it must be a whole number of GPUs, found {gpus:g}")
        if gpus > 0 and self.backend != "ray":
            raise ValueError(
                "gpus_per_worker applies to the ray backend only; the local backend places workers on "
                "the visible GPUs by itself when the agent's device is auto or cuda"
            )


def scenes_digest(scenes: list[tuple[str, str]]) -> str:
    """sha256 of (scene id, content hash) pairs, in run order."""
    text = "\n".join(f"{scene_id}:{content_hash}" for scene_id, content_hash in scenes)
    return hashlib.sha256(text.encode()).hexdigest()


def default_run_dir(config: ScoreConfig) -> Path:
    """``runs/<agent>-<suite>-<mode>`` with a file-safe agent name."""
    from metis_eval.runs.guard import run_dir_name

    return run_dir_name(config.agent, config.suite, config.mode)
