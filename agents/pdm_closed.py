"""PDM-Closed as an agent: NAVSIM's privileged rule-based reference planner."""

from __future__ import annotations

from agents.base import BaseAgent
from agents.types import Observation, Trajectory
from metrics.scoring import ScoringOptions, reference_plan
from scenarios.geometry import to_local


class PdmClosedAgent(BaseAgent):
    """NAVSIM's PDM-Closed (``metrics.pdm.planner``): 15 IDM proposals along the route, the best by its own score."""

    name = "pdm_closed"
    sensors = frozenset({"privileged"})

    def act(self, observation: Observation) -> Trajectory:
        """Plan from the privileged world state."""
        truth = observation.privileged
        if truth is None:
            raise ValueError("pdm_closed needs the privileged world state; the environment did not provide it")
        result = reference_plan(truth.scenario, truth.step, truth.ego_state, truth.frames, ScoringOptions())
        poses = result.poses[5:41:5]  # t = 0.5 .. 4.0 s
        return Trajectory(to_local(poses, truth.ego_state[:3]), {"proposal": int(result.best)})
