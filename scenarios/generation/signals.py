"""A cyclic traffic-light phase model (highway-env has no traffic lights)."""

from __future__ import annotations

import dataclasses

from scenarios.types import LightState

G, Y, R = LightState.GREEN, LightState.YELLOW, LightState.RED


@dataclasses.dataclass(frozen=True)
class SignalPlan:
    """Fixed-time signal control of a junction.

    Attributes:
        groups: Light-group ids, in the order of each phase's states.
        phases: (duration in s, state of every group) for each phase of the cycle.
        offset: Seconds into the cycle at scene time t = 0.
    """

    groups: tuple[int, ...]
    phases: tuple[tuple[float, tuple[LightState, ...]], ...]
    offset: float

    @property
    def cycle(self) -> float:
        """Cycle length in s."""
        return float(sum(duration for duration, _ in self.phases))

    def states_at(self, t: float) -> tuple[LightState, ...]:
        """State of every group at scene time ``t``."""
        within = (t + self.offset) % self.cycle
        for duration, states in self.phases:
            if within < duration - 1e-9:
                return states
            within -= duration
        return self.phases[-1][1]

    def state(self, group: int, t: float) -> LightState:
        """State of one group at scene time ``t``."""
        return self.states_at(t)[self.groups.index(group)]

    def phase_start(self, index: int) -> float:
        """Cycle time at which phase ``index`` starts."""
        return float(sum(d for d, _ in self.phases[:index]))


def two_group_plan(green: tuple[float, float], yellow: float = 4.0, all_red: float = 2.0) -> SignalPlan:
    """Groups 0 and 1 alternate: green, yellow, all-red, then the other group."""
    phases = (
        (green[0], (G, R)),
        (yellow, (Y, R)),
        (all_red, (R, R)),
        (green[1], (R, G)),
        (yellow, (R, Y)),
        (all_red, (R, R)),
    )
    return SignalPlan(groups=(0, 1), phases=phases, offset=0.0)


def anchored(plan: SignalPlan, phase: int, elapsed: float) -> SignalPlan:
    """The plan shifted so that at t = 0 phase ``phase`` has run for ``elapsed`` seconds."""
    return dataclasses.replace(plan, offset=plan.phase_start(phase) + elapsed)


@dataclasses.dataclass(frozen=True)
class MultiPlan:
    """Several junctions' plans side by side (an imported map has many signalised junctions).

    Attributes:
        plans: One plan per junction; their group ids are disjoint.
    """

    plans: tuple[SignalPlan, ...]

    @property
    def groups(self) -> tuple[int, ...]:
        """Every group id, plan after plan."""
        return tuple(g for plan in self.plans for g in plan.groups)

    def states_at(self, t: float) -> tuple[LightState, ...]:
        """State of every group at scene time ``t``."""
        return tuple(s for plan in self.plans for s in plan.states_at(t))

    def state(self, group: int, t: float) -> LightState:
        """State of one group at scene time ``t``."""
        return next(plan.state(group, t) for plan in self.plans if group in plan.groups)


def renamed(plan: SignalPlan, groups: tuple[int, ...]) -> SignalPlan:
    """``plan`` controlling ``groups`` instead of its own ids (same phases)."""
    return dataclasses.replace(plan, groups=groups)
