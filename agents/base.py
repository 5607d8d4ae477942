"""The Agent protocol and a base class with the defaults every driver shares."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:  # annotations only: the registry imports this module, and must not pay for numpy
    from agents.types import Observation, Trajectory

SENSORS = frozenset({"camera", "bev", "privileged"})
"""Observation parts an agent may ask for; the environment renders only what is asked."""


@runtime_checkable
class Agent(Protocol):
    """A driver.

    Attributes:
        name: Registry name.
        sensors: Which of ``SENSORS`` it needs.
    """

    name: str
    sensors: frozenset[str]

    def reset(self, info: Mapping[str, Any]) -> None:
        """Start a new scene (``info`` holds the scene id, mode and stage)."""

    def act(self, observation: Observation) -> Trajectory:
        """Plan from one observation."""

    def act_batch(self, observations: Sequence[Observation]) -> list[Trajectory]:
        """Plan for many scenes at once (one model call for learned agents)."""


class BaseAgent:
    """Defaults: stateless reset, ``act_batch`` as a loop over ``act``."""

    name = "base"
    sensors: frozenset[str] = frozenset()

    def reset(self, info: Mapping[str, Any]) -> None:
        """Stateless by default."""

    def act(self, observation: Observation) -> Trajectory:
        """Subclasses plan here."""
        raise NotImplementedError  # abstractmethod-like: every registered agent overrides it

    def act_batch(self, observations: Sequence[Observation]) -> list[Trajectory]:
        """Plan for each observation in turn."""
        return [self.act(observation) for observation in observations]
