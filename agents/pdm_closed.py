"""PDM-Closed as an agent: NAVSIM's privileged rule-based reference planner."""

from __future__ import annotations

from agents.base import BaseAgent
from agents.types import Observation, Trajectory
from metrics.pdm_closed import pdm_closed
from metrics.world import ScoringWorld, map_layers, red_lights
from scenarios.geometry import to_local


class PdmClosedAgent(BaseAgent):
    """IDM proposals along the route centreline, the best by our scorer (see ``metrics.pdm_closed``)."""

    name = "pdm_closed"
    sensors = frozenset({"privileged"})

    def act(self, observation: Observation) -> Trajectory:
        """Plan from the privileged world state."""
        truth = observation.privileged
        if truth is None:
            raise ValueError("pdm_closed needs the privileged world state; the environment did not provide it")
        scenario = truth.scenario
        layers = map_layers(scenario.roadmap, scenario.route)
        world = ScoringWorld(layers, truth.frames, red_lights(scenario, layers, truth.step, 41), truth.ego_state, None)
        result = pdm_closed(world, scenario.roadmap)
        poses = result.poses[5::5]  # t = 0.5 .. 4.0 s
        return Trajectory(to_local(poses, truth.ego_state[:3]), {"proposal": int(result.best)})
