"""Registration of the built-in agents."""

from __future__ import annotations

from agents.constant_velocity import ConstantVelocityAgent
from agents.human import HumanAgent
from agents.pdm_closed import PdmClosedAgent
from agents.registry import AGENTS
from agents.walking import StraightToTargetAgent, WalkingExpertAgent, WalkingPlannerAgent

AGENTS.register("constant_velocity", ConstantVelocityAgent)
AGENTS.register("human", HumanAgent)
AGENTS.register("pdm_closed", PdmClosedAgent)
AGENTS.register("straight_to_target", StraightToTargetAgent)
AGENTS.register("walking_expert", WalkingExpertAgent)
AGENTS.register("walking_planner", WalkingPlannerAgent)
# By name, imported on first use: the registry (and every CLI command) must not pay for torch.
AGENTS.register("metis", "agents.metis.agent:MetisAgent")
AGENTS.register("metis_walk", "agents.metis.walker:MetisWalkAgent")
