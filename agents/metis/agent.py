"""The ``metis`` agent: a checkpoint, action-only inference, plans for many scenes in one forward."""

from __future__ import annotations

import difflib
import os
import zlib
from collections.abc import Sequence

import numpy as np
import torch

from agents.base import BaseAgent
from agents.human import HumanAgent
from agents.metis.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from agents.metis.consistency import PlanMemory
from agents.metis.device import resolve_device, resolve_dtype
from agents.metis.normalization import turning_acceleration
from agents.metis.sampling import ORACLE_SELECTIONS, SELECTIONS, medoid, oracle_ade
from agents.types import Observation, Trajectory
from metrics.oracle import best_candidate, candidate_epdms

METIS_DEVICE_KINDS = ("cpu", "cuda")
"""Device types the agent runs on; ``auto`` never picks MPS (see the refusal in the constructor)."""
LATERAL_ACCELERATIONS = ("auto", "history", "state")
"""Where the model's lateral acceleration comes from (see ``MetisAgent``'s ``lateral_acceleration``)."""


class MetisAgent(BaseAgent):
    """Drives with a Metis checkpoint.

    Args:
        checkpoint: Checkpoint directory (default: the shipped tiny checkpoint).
        steps: Euler denoising steps K (the paper's 10; 2 is its fast setting). The default 5
            with 12 samples costs the model evaluations of 10 steps with 6 samples and measured
            better in closed loop (README, "How it drives").
        num_samples: Plans sampled per observation (best-of-N when above 1). The default, 12 by
            medoid at 5 steps, and ``consistency=0.5`` are the settings measured best for the
            shipped checkpoint in closed loop; 1 and 0 give the plain sampler.
        selection: Best-of-N rule: ``medoid`` (the consensus sample), or an oracle that reads the
            ground truth (so the agent asks for the privileged sensor, and its name and every plan
            say "oracle"): ``oracle_ade``, the sample closest to the logged expert, or
            ``oracle_pdm``, the sample with the highest EPDMS without EC against the log
            (``metrics.oracle.candidate_epdms``).
        with_video: Denoise future frames with the actions (slower; needed for ``joint`` models).
        cache: Reuse the current frame's keys and values across denoising steps.
        seed: Noise seed. An observation's noise depends only on (seed, scene): independent of
            batching, and the same at every replanning step of a scene, so consecutive plans differ
            only because the observation did (the flow ODE is deterministic given its noise), which
            keeps extended comfort (EC) from scoring sampling jitter.
        threads: torch CPU threads (default: leave torch's setting).
        t5_path: Local T5 directory for checkpoints with a T5 text encoder.
        show_future: With ``with_video``, decode the chosen sample's predicted future frames
            and attach them to the plan (``info["predicted_frames"]``, (T, H, W, 3) uint8) so
            recordings show what the model expected to see.
        micro_batch: Run the model on groups of exactly this many observations, padding the last
            group. float32 matrix products round differently for different row counts (measured:
            up to 7e-6 m between a plan computed alone and in a batch of 3), so a fixed shape is
            what makes a plan independent of how many scenes share its call. 0: exact-size
            batches (faster for batch 1, but plans then depend on the batch size).
        device: Where the model runs: ``auto`` (CUDA if available, else the CPU), ``cpu``,
            ``cuda`` or ``cuda:N``. An unavailable device is refused when the agent is built,
            naming what this machine has. ``mps`` is refused for now (the model's angles are
            float64, which MPS lacks). The noise is drawn on the CPU either way.
        dtype: Compute precision: ``auto`` (bfloat16 autocast on a CUDA GPU that supports it,
            float32 elsewhere), ``float32``, ``bfloat16`` or ``float16`` (autocast; the weights
            stay float32). Plans are bit-identical to earlier versions only on the CPU in float32.
        compile: ``torch.compile`` the model (the first plan pays the compilation; needs a C
            compiler on the CPU); plans are then close to, not bit-identical with, eager plans.
        consistency: Temporal ensembling weight in [0, 1): in a scene the agent drives in closed
            loop, each new plan keeps this share of the previous one (re-timed to now, see
            :mod:`agents.metis.consistency`), so consecutive plans agree. 0 plans every round
            independently; pseudo mode always does.
        lateral_acceleration: The ego status's lateral acceleration the model reads: ``history``
            (forward speed times the yaw rate over the last 0.5 s of the pose history, see
            :func:`~agents.metis.normalization.turning_acceleration`), ``state`` (the
            observation's, as it comes) or ``auto``: what the checkpoint was trained on
            (``history`` for checkpoints whose metadata says ``lateral_acceleration:
            yaw_rate``, ``state`` for the older ones, trained on logged values). NAVSIM's
            simulator, and so ours, reports a lateral acceleration of 0 for every simulated state,
            while a logged turn reports its centripetal acceleration (about 2 m/s^2), so with
            ``state`` a model trained on logs reads a closed-loop ego in mid-turn as not turning
            (``benchmarks/turn_diagnostic.py``).
    """

    name = "metis"
    sensors = frozenset({"camera"})

    def __init__(
        self,
        checkpoint: str | os.PathLike | None = None,
        steps: int = 5,
        num_samples: int = 12,
        selection: str = "medoid",
        with_video: bool = False,
        cache: bool = True,
        seed: int = 0,
        threads: int | None = None,
        t5_path: str | os.PathLike | None = None,
        show_future: bool = False,
        micro_batch: int = 8,
        device: str = "auto",
        dtype: str = "auto",
        compile: bool = False,
        consistency: float = 0.5,
        lateral_acceleration: str = "auto",
    ) -> None:
        if not 0.0 <= float(consistency) < 1.0:
            raise ValueError(f"metis: consistency: expected a weight in [0, 1), found {consistency}")
        if int(steps) < 1 or int(num_samples) < 1:
            raise ValueError(f"metis: steps and num_samples must be at least 1, found {steps} and {num_samples}")
        _check_selection(selection)
        if lateral_acceleration not in LATERAL_ACCELERATIONS:
            raise ValueError(
                f"metis: lateral_acceleration: expected one of {LATERAL_ACCELERATIONS}, found {lateral_acceleration!r}"
            )
        # Resolved before the checkpoint is read, so an unavailable device is the first and only error.
        if str(device).strip().lower().startswith("mps"):
            raise ValueError(
                f"metis: device: {device!r} is not supported yet: the model computes its RoPE and timestep "
                "angles in float64, which MPS lacks; use device=cpu"
            )
        self.device = resolve_device(device, option="metis: device", kinds=METIS_DEVICE_KINDS)
        self.dtype = resolve_dtype(dtype, self.device, option="metis: dtype")
        if threads is not None:
            torch.set_num_threads(int(threads))
        self.checkpoint = str(checkpoint if checkpoint is not None else DEFAULT_CHECKPOINT)
        self.policy = load_checkpoint(self.checkpoint, t5_path=t5_path, device=self.device)
        self.policy.compute_dtype = self.dtype
        if compile:
            self.policy.compile()
        if self.policy.config.mask == "joint" and not with_video:
            raise ValueError(
                f"{self.checkpoint}: a 'joint'-mask model needs with_video=True (its actions attend video)"
            )
        self.lateral_acceleration = trained_lateral(self.policy.metadata, lateral_acceleration)
        self.steps, self.num_samples, self.selection = int(steps), int(num_samples), selection
        self.with_video, self.cache, self.seed = bool(with_video), bool(cache), int(seed)
        if show_future and not with_video:
            raise ValueError("metis: show_future needs with_video=True (action-only inference predicts no frames)")
        self.show_future = bool(show_future)
        if int(micro_batch) < 0:
            raise ValueError(f"metis: micro_batch must be >= 0, found {micro_batch}")
        self.micro_batch = int(micro_batch)
        self.oracle = selection in ORACLE_SELECTIONS and self.num_samples > 1
        if self.oracle:
            self.name = f"metis[oracle best-of-{self.num_samples}]"
            self.sensors = frozenset({"camera", "privileged"})
        self._expert = HumanAgent()
        self.memory = PlanMemory(float(consistency))

    def reset(self, info) -> None:
        """Start a scene: its previous plans are forgotten (and kept from now on in closed loop)."""
        self.memory.reset(str(info.get("scene_id")), info.get("mode") == "closed-loop")

    def act(self, observation: Observation) -> Trajectory:
        """One plan."""
        return self.act_batch([observation])[0]

    def _noise(self, observation: Observation) -> tuple[torch.Tensor, torch.Tensor | None]:
        # Drawn on the CPU in float64 whatever the device: the CPU generator's stream is the same
        # on every machine, so a scene starts from the same noise on a GPU as on the CPU.
        key = f"{self.seed}|{observation.scene_id}"
        generator = torch.Generator().manual_seed(zlib.crc32(key.encode()))
        noise = torch.randn(self.num_samples, 8, 3, generator=generator, dtype=torch.float64)
        video = None
        if self.with_video:
            video = torch.randn(
                self.policy.video_noise_shape(self.num_samples), generator=generator, dtype=torch.float64
            )
        return noise, video

    def act_batch(self, observations: Sequence[Observation]) -> list[Trajectory]:
        """Plans for many observations with one model call per denoising step (per micro-batch)."""
        for obs in observations:  # checked before the model runs
            self._check(obs)
        size = self.micro_batch or len(observations)
        plans: list[Trajectory] = []
        for start in range(0, len(observations), size):
            group = list(observations[start : start + size])
            padded = group + [group[-1]] * (size - len(group))
            plans += self._plan_group(padded)[: len(group)]
        return [self._ensembled(obs, plan) for obs, plan in zip(observations, plans, strict=True)]

    def _ensembled(self, observation: Observation, plan: Trajectory) -> Trajectory:
        """The plan blended with the scene's previous one where the memory applies (after padding is cut)."""
        if self.memory.weight == 0.0:
            return plan
        poses, blended = self.memory.apply(observation.scene_id, observation.time_s, observation.history, plan.poses)
        return Trajectory(poses, {**plan.info, "consistency": self.memory.weight, "blended": blended})

    def _check(self, observation: Observation) -> None:
        """Refuse an observation without what the agent reads, naming the scene."""
        if observation.camera is None:
            raise ValueError(f"{observation.scene_id}: metis needs the front camera; the observation has none")
        if self.oracle and observation.privileged is None:  # the environment decides what an agent sees
            raise ValueError(
                f"{observation.scene_id}: metis selection {self.selection!r} is an oracle that reads the "
                "privileged world state, and this observation has none; run the agent where the 'privileged' "
                "sensor it declares is provided"
            )

    def _plan_group(self, observations: list[Observation]) -> list[Trajectory]:
        policy = self.policy
        current = policy.encode_current(np.stack([o.camera for o in observations]))
        ctx = policy.context(
            np.stack([o.ego_status.velocity for o in observations]),
            np.stack([self._acceleration(o) for o in observations]),
            np.array([o.ego_status.command for o in observations]),
            [o.instruction for o in observations],
        )
        noises = [self._noise(o) for o in observations]
        noise = torch.stack([n for n, _ in noises])
        video = torch.cat([v for _, v in noises]).to(policy.dtype) if self.with_video else None
        out = policy.plan(
            current, ctx, noise, self.steps, cache=self.cache, with_video=self.with_video, video_noise=video
        )
        plans = [self._choose(obs, out.poses[i]) for i, obs in enumerate(observations)]
        if self.show_future:
            plans = [self._with_future(p, current, out.future, i) for i, p in enumerate(plans)]
        return plans

    def _acceleration(self, observation: Observation) -> np.ndarray:
        """(2,) the acceleration the model reads (see ``lateral_acceleration``)."""
        acceleration = np.asarray(observation.ego_status.acceleration, dtype=np.float64)
        if self.lateral_acceleration == "state":
            return acceleration
        lateral = turning_acceleration(observation.ego_status.velocity, observation.history)
        return np.array([acceleration[0], lateral])

    @property
    def checkpoint_sha256(self) -> str:
        """The weights' sha256 (recorded with every rollout)."""
        return self.policy.sha256

    def _with_future(self, plan: Trajectory, current: torch.Tensor, future: torch.Tensor, i: int) -> Trajectory:
        row = i * self.num_samples + int(plan.info["sample"])
        frames = self.policy.decode(current[i : i + 1], future[row : row + 1])[0, 1:]
        return Trajectory(plan.poses, {**plan.info, "predicted_frames": frames})

    def _choose(self, observation: Observation, candidates: np.ndarray) -> Trajectory:
        index = self._select(observation, candidates) if self.num_samples > 1 else 0
        info = {
            "agent": self.name,
            "inference": "with-video" if self.with_video else "action-only",
            "steps": self.steps,
            "num_samples": self.num_samples,
            "selection": self.selection if self.num_samples > 1 else "single",
            "oracle": self.oracle,
            "sample": int(index),
            "checkpoint_sha256": self.policy.sha256,
        }
        return Trajectory(candidates[index], info)

    def _select(self, observation: Observation, candidates: np.ndarray) -> int:
        """The best-of-N index among (N, 8, 3) candidates (ego frame; N = ``num_samples`` > 1)."""
        if self.selection == "medoid":
            return medoid(candidates)
        truth = observation.privileged  # present: act_batch checked it
        if self.selection == "oracle_ade":
            return oracle_ade(candidates, self._expert.act(observation).poses)
        return best_candidate(candidate_epdms(truth.scenario, truth.step, truth.ego_state, candidates))


def trained_lateral(metadata: dict, option: str) -> str:
    """``history`` or ``state``: the option, or for ``auto`` what the checkpoint's training data used."""
    if option != "auto":
        return option
    return "history" if metadata.get("lateral_acceleration") == "yaw_rate" else "state"


def _check_selection(selection: str) -> None:
    """Refuse an unknown best-of-N rule, naming the rules and the closest one."""
    if selection not in SELECTIONS:
        close = difflib.get_close_matches(str(selection), SELECTIONS, n=2)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise ValueError(f"metis: selection: expected one of {SELECTIONS}, found {selection!r}{hint}")
