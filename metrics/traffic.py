"""Traffic policies for scoring: what the background agents do while a plan is judged.

- ``log``: the logged tracks replay (``ScoringOptions.traffic = None``), with tracks that
  overlap the ego at t = 0 removed, as NAVSIM's ``LogReplayTrafficAgents`` does;
- ``navsim-idm``: NAVSIM v2.2's reactive policy (``NavsimIDMTrafficAgents``, the policy of its
  two-stage ``run_pdm_score.py``), see :mod:`scenarios.navsim_idm`;
- ``reactive``: this project's own IDM drivers (:mod:`scenarios.reactive`), which follow the
  roadblocks and lane changes of their log and obey lights; not NAVSIM's.

Reactive policies see the simulated ego; their frame 0 is the log, unfiltered, as in NAVSIM.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from metrics.world import FRAMES_V1
from scenarios.logs import Tracks
from scenarios.navsim_idm import navsim_idm_rollout
from scenarios.reactive import reactive_rollout
from scenarios.scenario import Scenario

TRAFFIC_MODES = ("log", "reactive", "navsim-idm")
"""Traffic modes, as the CLI, configs, tables and recordings name them."""

TrafficPolicy = Callable[[Scenario, int, np.ndarray], Tracks]
"""(scenario, start step, (41, 11) ego states) -> agent frames; reactive traffic reacts to the ego."""


def reactive_policy(scenario: Scenario, start: int, ego_states: np.ndarray) -> Tracks:
    """This project's reactive drivers reacting to ``ego_states`` (41, 11) from log step ``start``, 50 frames."""
    return reactive_rollout(scenario, start, ego_states, extra_frames=FRAMES_V1 - len(ego_states))


def navsim_idm_policy(scenario: Scenario, start: int, ego_states: np.ndarray) -> Tracks:
    """NAVSIM's reactive IDM reacting to ``ego_states`` (41, 11) from log step ``start``, 50 frames."""
    return navsim_idm_rollout(scenario, start, ego_states, extra_frames=FRAMES_V1 - len(ego_states))


_POLICIES: dict[str, TrafficPolicy | None] = {"log": None, "reactive": reactive_policy, "navsim-idm": navsim_idm_policy}


def traffic_policy(mode: str) -> TrafficPolicy | None:
    """The scoring policy of a traffic mode (None: log replay).

    Raises:
        ValueError: For an unknown mode, naming the known ones.
    """
    if mode not in _POLICIES:
        raise ValueError(f"traffic: expected one of {TRAFFIC_MODES}, found {mode!r}")
    return _POLICIES[mode]
