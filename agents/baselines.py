"""Registration of the built-in agents."""

from __future__ import annotations

from agents.pdm_closed import PdmClosedAgent
from agents.registry import AGENTS

AGENTS.register("pdm_closed", PdmClosedAgent)
