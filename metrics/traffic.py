"""Traffic policies for scoring: what the background agents do while a plan is judged.

- ``log``: the logged tracks replay (``ScoringOptions.traffic = None``), with tracks that
  overlap the ego at t = 0 removed, as NAVSIM's ``LogReplayTrafficAgents`` does;
- ``navsim-idm``: NAVSIM v2.2's reactive policy (``NavsimIDMTrafficAgents``, the policy of its
  two-stage ``run_pdm_score.py``), see :mod:`scenarios.navsim_idm`;
- ``reactive``: this project's own IDM drivers (:mod:`scenarios.reactive`), which follow the
  roadblocks and lane changes of their log and obey lights; not NAVSIM's.

Reactive policies see the simulated ego; their frame 0 is the log, unfiltered, as in NAVSIM.
They are imported on first use: they import highway-env (with matplotlib and pandas, 1-3 s),
which a process that never runs reactive traffic (a run's driver, a report, a replay) should
not pay; the fork server of a run that uses them imports them once for its workers
(:func:`metis_eval.runs.pool.preload`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from metrics.world import FRAMES_V1
from scenarios.logs import Tracks
from scenarios.scenario import Scenario

TRAFFIC_MODES = ("log", "reactive", "navsim-idm")
"""Traffic modes, as the CLI, configs, tables and recordings name them."""

TrafficPolicy = Callable[[Sequence[Scenario], Sequence[int], np.ndarray], list[Tracks]]
"""(scenarios, start steps, (W, 41, 11) ego states) -> one agent-frames ``Tracks`` per rollout.

Batched: a scorer asks for all the rollouts of a scene's frames (or proposals) at once, and
reactive traffic reacts to each rollout's own ego.
"""


def reactive_policy(scenarios: Sequence[Scenario], starts: Sequence[int], ego_states: np.ndarray) -> list[Tracks]:
    """This project's reactive drivers reacting to each ego (W, 41, 11), 50 frames each, in one fleet."""
    from scenarios.reactive import reactive_rollouts  # on use: see the module's docstring

    return reactive_rollouts(scenarios, starts, ego_states, extra_frames=FRAMES_V1 - ego_states.shape[1])


def navsim_idm_policy(scenarios: Sequence[Scenario], starts: Sequence[int], ego_states: np.ndarray) -> list[Tracks]:
    """NAVSIM's reactive IDM reacting to each ego (W, 41, 11), 50 frames each."""
    from scenarios.navsim_idm import navsim_idm_rollout  # on use: see the module's docstring

    extra = FRAMES_V1 - ego_states.shape[1]
    return [
        navsim_idm_rollout(sc, start, ego, extra_frames=extra)
        for sc, start, ego in zip(scenarios, starts, ego_states, strict=True)
    ]


_POLICIES: dict[str, TrafficPolicy | None] = {"log": None, "reactive": reactive_policy, "navsim-idm": navsim_idm_policy}


def traffic_policy(mode: str) -> TrafficPolicy | None:
    """The scoring policy of a traffic mode (None: log replay).

    Raises:
        ValueError: For an unknown mode, naming the known ones.
    """
    if mode not in _POLICIES:
        raise ValueError(f"traffic: expected one of {TRAFFIC_MODES}, found {mode!r}")
    return _POLICIES[mode]
