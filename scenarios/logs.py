"""Time-indexed logs: background tracks, the expert ego drive and traffic-light states.

Every array is indexed by step at ``SIM_DT`` (0.1 s). Invalid entries (an agent not yet or no
longer present, a synthetic scene's unknown future) hold exactly 0.0 so that files round-trip
and hashes do not depend on garbage.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from scenarios.types import STATE_DIM, AgentType, LightState
from scenarios.validation import ValidationError, check_array, check_enum_values

_TRACK_STATE_FIELDS = ("x", "y", "heading", "vx", "vy")


@dataclasses.dataclass(frozen=True, eq=False)
class Tracks:
    """Background objects over time (everything but the ego).

    Positions are box centres in the world frame. Sizes are per agent: NAVSIM takes an object's
    box from its first observation, so a per-step size would never be read.

    Attributes:
        ids: (num_agents,) int64 unique track ids.
        agent_type: (num_agents,) int8 :class:`AgentType` values.
        length: (num_agents,) float64 box length in m.
        width: (num_agents,) float64 box width in m.
        x: (num_agents, num_steps) float64 centre x in m.
        y: (num_agents, num_steps) float64 centre y in m.
        heading: (num_agents, num_steps) float64 heading in rad, wrapped to (-pi, pi].
        vx: (num_agents, num_steps) float64 world-frame velocity x in m/s.
        vy: (num_agents, num_steps) float64 world-frame velocity y in m/s.
        valid: (num_agents, num_steps) bool, whether the agent exists at that step.
    """

    ids: np.ndarray
    agent_type: np.ndarray
    length: np.ndarray
    width: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    valid: np.ndarray

    @property
    def num_agents(self) -> int:
        """Number of tracked objects."""
        return int(self.ids.shape[0])

    @property
    def num_steps(self) -> int:
        """Number of logged steps."""
        return int(self.valid.shape[1])

    def validate(self, num_steps: int | None = None) -> None:
        """Raise :class:`ValidationError` on the first field that breaks the model.

        Args:
            num_steps: Required number of steps, if known (the scenario's).
        """
        check_array("Tracks.ids", self.ids, np.int64, (None,))
        a = self.ids.shape[0]
        if len(np.unique(self.ids)) != a:
            raise ValidationError("Tracks.ids", "unique ids", f"{a - len(np.unique(self.ids))} duplicates")
        check_array("Tracks.agent_type", self.agent_type, np.int8, (a,))
        check_enum_values("Tracks.agent_type", self.agent_type, [t.value for t in AgentType])
        for name in ("length", "width"):
            check_array(f"Tracks.{name}", getattr(self, name), np.float64, (a,))
            if np.any(getattr(self, name) <= 0):
                raise ValidationError(f"Tracks.{name}", "positive sizes", describe_min(getattr(self, name)))
        check_array("Tracks.valid", self.valid, np.bool_, (a, num_steps))
        t = self.valid.shape[1]
        for name in _TRACK_STATE_FIELDS:
            check_array(f"Tracks.{name}", getattr(self, name), np.float64, (a, t))
            _check_zero_when_invalid(f"Tracks.{name}", getattr(self, name), self.valid)
        _check_wrapped("Tracks.heading", self.heading)


@dataclasses.dataclass(frozen=True, eq=False)
class EgoLog:
    """The expert's drive: NAVSIM's 11-float state at the rear axle (see :class:`StateIndex`).

    Attributes:
        states: (num_steps, 11) float64 states; velocities and accelerations in the ego frame.
        valid: (num_steps,) bool; a synthetic stage-2 scene has no logged future.
    """

    states: np.ndarray
    valid: np.ndarray

    @property
    def num_steps(self) -> int:
        """Number of logged steps."""
        return int(self.valid.shape[0])

    def validate(self, num_steps: int | None = None) -> None:
        """Raise :class:`ValidationError` on the first field that breaks the model."""
        check_array("EgoLog.valid", self.valid, np.bool_, (num_steps,))
        check_array("EgoLog.states", self.states, np.float64, (self.valid.shape[0], STATE_DIM))
        _check_zero_when_invalid("EgoLog.states", self.states, self.valid[:, None])
        _check_wrapped("EgoLog.states[:, heading]", self.states[:, 2])


@dataclasses.dataclass(frozen=True, eq=False)
class TrafficLights:
    """Traffic-light group states over time.

    Attributes:
        group_ids: (num_groups,) int64 ids matching ``Lane.light_group`` and ``StopLine.light_group``.
        states: (num_groups, num_steps) int8 :class:`LightState` values.
    """

    group_ids: np.ndarray
    states: np.ndarray

    @property
    def num_groups(self) -> int:
        """Number of light groups."""
        return int(self.group_ids.shape[0])

    def state_of(self, group: int, step: int) -> LightState:
        """State of ``group`` at ``step``; groups not in the log are ``UNKNOWN``."""
        hit = np.flatnonzero(self.group_ids == group)
        if hit.size == 0:
            return LightState.UNKNOWN
        return LightState(int(self.states[hit[0], step]))

    def validate(self, num_steps: int | None = None) -> None:
        """Raise :class:`ValidationError` on the first field that breaks the model."""
        check_array("TrafficLights.group_ids", self.group_ids, np.int64, (None,))
        g = self.group_ids.shape[0]
        if len(np.unique(self.group_ids)) != g:
            raise ValidationError("TrafficLights.group_ids", "unique ids", "duplicates")
        check_array("TrafficLights.states", self.states, np.int8, (g, num_steps))
        check_enum_values("TrafficLights.states", self.states, [s.value for s in LightState])


def describe_min(values: np.ndarray) -> str:
    """Describe the smallest entry of an array and where it is."""
    i = int(np.argmin(values))
    return f"{values[i]} at index {i}"


def _check_zero_when_invalid(field: str, values: np.ndarray, valid: np.ndarray) -> None:
    mask = np.broadcast_to(~valid, values.shape)
    bad = mask & (values != 0.0)
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValidationError(field, "0.0 wherever valid is False", f"{values[index]} at {index}")


def _check_wrapped(field: str, heading: np.ndarray) -> None:
    bad = (heading <= -np.pi) | (heading > np.pi)
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValidationError(field, "headings in (-pi, pi]", f"{heading[index]} at {index}")
