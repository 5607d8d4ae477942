"""Time-indexed logs: background tracks, the expert ego drive and traffic-light states.

Every array is indexed by step at ``SIM_DT`` (0.1 s). Invalid entries (an agent not yet or no
longer present, a synthetic scene's unknown future) hold exactly 0.0 so that files round-trip
and hashes do not depend on garbage.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import numpy as np

from scenarios.geometry import box_corners
from scenarios.types import STATE_DIM, AgentType, LightState
from scenarios.validation import ValidationError, check_array, check_enum_values

TRACK_STATE_FIELDS = ("x", "y", "heading", "vx", "vy")


@dataclasses.dataclass(frozen=True, eq=False)
class Tracks:
    """Background objects over time (everything but the ego): the one agent container.

    A scene's log, the boxes a scorer judges a plan against (a window of the log, or a traffic
    policy's frames), and the agents at one simulated step (``num_steps == 1``) are all
    ``Tracks``; :meth:`concat` joins steps, :meth:`window` and :meth:`at` cut them.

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

    def with_states(self, **states: np.ndarray) -> Tracks:
        """The same agents with other states (any of x, y, heading, vx, vy, valid)."""
        return dataclasses.replace(self, **states)

    def window(self, start: int, num_steps: int) -> Tracks:
        """Steps ``start .. start + num_steps - 1``; steps past the end are invalid (zeros)."""
        stop = min(start + num_steps, self.num_steps)
        pad = ((0, 0), (0, num_steps - max(stop - start, 0)))
        return self.with_states(
            **{name: np.pad(getattr(self, name)[:, start:stop], pad) for name in (*TRACK_STATE_FIELDS, "valid")}
        )

    def at(self, step: int) -> Tracks:
        """The agents at one step (a one-step ``Tracks``; invalid past the end)."""
        if not 0 <= step < self.num_steps:
            return self.window(step, 1)
        return self.with_states(
            **{name: getattr(self, name)[:, step : step + 1] for name in (*TRACK_STATE_FIELDS, "valid")}
        )

    def without(self, rows: np.ndarray) -> Tracks:
        """The same tracks with agents at ``rows`` removed."""
        keep = np.ones(self.num_agents, dtype=bool)
        keep[rows] = False
        return Tracks(**{f.name: getattr(self, f.name)[keep] for f in dataclasses.fields(self)})

    @classmethod
    def concat(cls, parts: Sequence[Tracks]) -> Tracks:
        """Steps of the same agents joined in time (ids, types and sizes from the first part)."""
        first = parts[0]
        return first.with_states(
            **{
                name: np.concatenate([getattr(p, name) for p in parts], axis=1)
                for name in (*TRACK_STATE_FIELDS, "valid")
            }
        )

    @classmethod
    def concat_agents(cls, parts: Sequence[Tracks]) -> Tracks:
        """Agents of tracks with the same steps stacked (rows of the first part first)."""
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(cls)})

    @functools.cached_property
    def corners(self) -> np.ndarray:
        """(A, T, 4, 2) box corners (FL, RL, RR, FR)."""
        return box_corners(self.x, self.y, self.heading, self.length[:, None], self.width[:, None])

    @functools.cached_property
    def first_seen(self) -> np.ndarray:
        """(A,) first valid step of each agent (-1 if never valid)."""
        seen = self.valid.any(axis=1)
        return np.where(seen, np.argmax(self.valid, axis=1), -1)

    @functools.cached_property
    def initial_speed(self) -> np.ndarray:
        """(A,) speed at first appearance: NAVSIM judges a track by its first observation."""
        rows = np.arange(self.num_agents)
        first = np.maximum(self.first_seen, 0)
        return np.hypot(self.vx[rows, first], self.vy[rows, first])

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
        for name in TRACK_STATE_FIELDS:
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
