"""Drivers: the Agent protocol and registry, observation and trajectory types, baselines, Metis.

Imports ``metrics`` and ``scenarios`` only; an agent never sees the environment, only an
:class:`~agents.types.Observation`.
"""

from agents.base import Agent, BaseAgent
from agents.registry import AGENTS, make_agent
from agents.types import EgoStatus, Observation, Privileged, Trajectory

__all__ = ["AGENTS", "Agent", "BaseAgent", "EgoStatus", "Observation", "Privileged", "Trajectory", "make_agent"]
