"""Drivers: the Agent protocol and registry, observation and trajectory types, baselines, Metis.

Imports ``metrics`` and ``scenarios`` only; an agent never sees the environment, only an
:class:`~agents.types.Observation`.

The observation and trajectory types (numpy, ``scenarios``) are imported on first use (PEP 562),
so the registry alone, which ``metis-eval agents list`` needs, imports neither.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from agents.base import Agent, BaseAgent
from agents.registry import AGENTS, make_agent

if TYPE_CHECKING:
    from agents.types import EgoStatus, Observation, Privileged, Trajectory

_TYPES = ("EgoStatus", "Observation", "Privileged", "Trajectory")

__all__ = ["AGENTS", "Agent", "BaseAgent", "EgoStatus", "Observation", "Privileged", "Trajectory", "make_agent"]


def __getattr__(name: str) -> Any:
    """The types of :mod:`agents.types`, imported on first access."""
    if name not in _TYPES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module("agents.types"), name)
    globals()[name] = value
    return value
