"""Traffic policies for scoring: what the background agents do while a plan is judged.

Log replay is the default (``ScoringOptions.traffic = None``). ``reactive_policy`` turns the
logged vehicles into IDM drivers that react to the simulated ego (NAVSIM's
``NavsimIDMTrafficAgents``); frame 0 is the log, unfiltered, as in NAVSIM.
"""

from __future__ import annotations

import numpy as np

from metrics.world import FRAMES_V1, AgentFrames
from scenarios.reactive import reactive_rollout
from scenarios.scenario import Scenario


def reactive_policy(scenario: Scenario, start: int, ego_states: np.ndarray) -> AgentFrames:
    """Agents reacting to ``ego_states`` (41, 11) from log step ``start``, 50 frames."""
    snapshots = reactive_rollout(scenario, start, ego_states, extra_frames=FRAMES_V1 - len(ego_states))
    t = scenario.tracks
    stack = {
        name: np.stack([getattr(s, name) for s in snapshots], axis=1)
        for name in ("x", "y", "heading", "vx", "vy", "valid")
    }
    return AgentFrames(ids=t.ids, agent_type=t.agent_type, length=t.length, width=t.width, **stack)
