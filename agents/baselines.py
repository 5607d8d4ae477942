"""Registration of the built-in agents.

Every one by ``"module:attribute"``, imported on first use: the registry (and every CLI command)
must not pay for torch (Metis), the scorer (PDM-Closed: scipy) or shapely (the human, the
walkers), and ``agents list`` reads their options from the source (:mod:`agents.source_signature`).
"""

from __future__ import annotations

from agents.registry import AGENTS

AGENTS.register("constant_velocity", "agents.constant_velocity:ConstantVelocityAgent")
AGENTS.register("human", "agents.human:HumanAgent")
AGENTS.register("pdm_closed", "agents.pdm_closed:PdmClosedAgent")
AGENTS.register("straight_to_target", "agents.walking:StraightToTargetAgent")
AGENTS.register("walking_expert", "agents.walking:WalkingExpertAgent")
AGENTS.register("walking_planner", "agents.walking:WalkingPlannerAgent")
AGENTS.register("metis", "agents.metis.agent:MetisAgent")
AGENTS.register("metis_walk", "agents.metis.walker:MetisWalkAgent")
