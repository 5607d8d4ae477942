"""Registration of the built-in agents."""

from __future__ import annotations

from agents.constant_velocity import ConstantVelocityAgent
from agents.human import HumanAgent
from agents.pdm_closed import PdmClosedAgent
from agents.registry import AGENTS

AGENTS.register("constant_velocity", ConstantVelocityAgent)
AGENTS.register("human", HumanAgent)
AGENTS.register("pdm_closed", PdmClosedAgent)


def _metis(**options):
    """The Metis agent; imported on first use so the registry does not pay for torch."""
    from agents.metis.agent import MetisAgent

    return MetisAgent(**options)


AGENTS.register("metis", _metis)
