"""The golden plans of the shipped Metis checkpoint on the CPU: ``python -m tests.golden_metis`` rewrites them.

The observations are the first pseudo-mode frames (t0, log replay) of two ``mini`` scenes, as the
environment renders them; each plan is stored as float64 lists, which JSON round-trips exactly.
The file also records the cameras' sha256, so a test can tell "the renderer changed" (regenerate)
from "the model's arithmetic changed" (a regression).

Rewrite it only when a change is *meant* to move the CPU plans (new weights, a new sampler), and
say so in the change.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from agents.types import Observation

GOLDEN = Path(__file__).resolve().parent / "fixtures" / "golden" / "metis_plans_cpu.json"
SCENES = ("mini-00000-following", "mini-00003-cut_in")
VARIANTS: dict[str, dict] = {
    "steps2": {"steps": 2, "num_samples": 1},
    "steps2_with_video": {"steps": 2, "with_video": True, "num_samples": 1},
    "defaults": {},
}
"""Agent options of each stored set of plans (the other options are the agent's defaults;
``defaults`` is the shipped setting: 5 steps, best-of-12 by medoid)."""
THREADS = 1
"""torch CPU threads of the golden run: float32 reductions split differently over 1 and 2 threads
(measured: plans differ by 4.4e-6 m), so the plans are bit-identical only at a fixed thread count;
1 is what the test suite runs with (tests/conftest.py sets OMP_NUM_THREADS=1)."""


def observations() -> list[Observation]:
    """The t0 observation of each of :data:`SCENES` (front camera, log-replay traffic)."""
    from metis_eval.env import core
    from metis_eval.env.config import EnvConfig
    from scenarios.suites import load_suite

    suite = load_suite("mini")
    config = EnvConfig(mode="pseudo", reward="none")
    found = []
    for scene_id in SCENES:
        scene = suite.load(scene_id)
        state = core.reset(scene, config, expert_log=scene.ego.states)
        found.append(core.observe(state, core.Sensors(scene, config)))
    return found


def camera_sha256(observation: Observation) -> str:
    """Digest of an observation's camera frame."""
    return hashlib.sha256(np.ascontiguousarray(observation.camera).tobytes()).hexdigest()


def plans(options: dict, observations_: list[Observation], **extra) -> list[list[list[float]]]:
    """The shipped checkpoint's plans for ``observations_`` under ``options`` (plus ``extra``), at :data:`THREADS`."""
    import torch

    from agents import make_agent

    before = torch.get_num_threads()
    torch.set_num_threads(THREADS)
    try:
        agent = make_agent("metis", **options, **extra)
        return [p.poses.astype(np.float64).tolist() for p in agent.act_batch(observations_)]
    finally:
        torch.set_num_threads(before)  # the setting is process-wide: leave it as found


def write(path: Path = GOLDEN) -> dict:
    """Compute and write the golden document; returns it."""
    obs = observations()
    document = {
        "what": "plans of agents/metis/default on the CPU (float32), t0 of two mini scenes; tests/golden_metis.py",
        "scenes": list(SCENES),
        "threads": THREADS,
        "camera_sha256": [camera_sha256(o) for o in obs],
        "plans": {name: {"options": options, "poses": plans(options, obs)} for name, options in VARIANTS.items()},
    }
    path.write_text(json.dumps(document, indent=1) + "\n")
    return document


if __name__ == "__main__":
    written = write(Path(sys.argv[1]) if len(sys.argv) > 1 else GOLDEN)
    print(f"wrote {GOLDEN if len(sys.argv) == 1 else sys.argv[1]}: {len(written['plans'])} variants")
