"""The metric registry: sub-metrics by name, each a pure function over arrays.

A metric is ``fn(inputs: MetricInput) -> MetricResult`` with per-proposal values and the first
violating step of each proposal for debugging. The registry fails loudly on a duplicate name and
on an unknown one (with "did you mean").
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Callable, Iterator, Mapping

import numpy as np

from metrics.ego_area import EgoArea
from metrics.world import ScoringWorld


@dataclasses.dataclass(frozen=True)
class MetricResult:
    """One sub-metric for every proposal.

    Attributes:
        value: (P,) float64 scores.
        first_step: (P,) int64 step of the first violation (or the deciding step), -1 if none.
        detail: Extra per-proposal arrays (e.g. the colliding track id), for debugging.
    """

    value: np.ndarray
    first_step: np.ndarray
    detail: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class MetricInput:
    """What every metric may read.

    Attributes:
        states: (P, T, 11) simulated rear-axle states, T = 41 (t = 0 .. 4 s).
        world: Map layers, agent frames, red lights, history.
        area: Ego-area flags per (proposal, step).
        results: Metrics computed earlier in the same call (for EP's multipliers).
    """

    states: np.ndarray
    world: ScoringWorld
    area: EgoArea
    results: Mapping[str, MetricResult]

    @property
    def num_proposals(self) -> int:
        """P."""
        return int(self.states.shape[0])


MetricFn = Callable[[MetricInput], MetricResult]


@dataclasses.dataclass(frozen=True)
class MetricSpec:
    """A registered metric.

    Attributes:
        name: Registry key.
        fn: The metric function.
        values: Allowed values ("binary", "ternary" {0, .5, 1} or "unit" [0, 1]).
        requires: Metrics that must be computed first.
        description: One line for tables and docs.
    """

    name: str
    fn: MetricFn
    values: str
    requires: tuple[str, ...] = ()
    description: str = ""


class MetricRegistry:
    """An explicit name -> metric map."""

    def __init__(self) -> None:
        self._specs: dict[str, MetricSpec] = {}

    def register(
        self, name: str, *, values: str, requires: tuple[str, ...] = (), description: str = ""
    ) -> Callable[[MetricFn], MetricFn]:
        """Decorator registering ``fn`` under ``name``.

        Raises:
            ValueError: If ``name`` is taken or ``values`` is not a known kind.
        """
        if values not in ("binary", "ternary", "unit"):
            raise ValueError(f"metric {name!r}: values must be 'binary', 'ternary' or 'unit', got {values!r}")

        def decorate(fn: MetricFn) -> MetricFn:
            if name in self._specs:
                raise ValueError(f"metric {name!r} is already registered (by {self._specs[name].fn.__qualname__})")
            self._specs[name] = MetricSpec(
                name, fn, values, requires, description or (fn.__doc__ or "").strip().split("\n")[0]
            )
            return fn

        return decorate

    def get(self, name: str) -> MetricSpec:
        """The metric registered as ``name``.

        Raises:
            KeyError: For an unknown name, with the closest known names.
        """
        if name not in self._specs:
            close = difflib.get_close_matches(name, list(self._specs), n=3)
            hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise KeyError(f"unknown metric {name!r}{hint} Registered: {', '.join(self._specs)}")
        return self._specs[name]

    def names(self) -> list[str]:
        """Registered names, in registration order."""
        return list(self._specs)

    def __iter__(self) -> Iterator[MetricSpec]:
        return iter(self._specs.values())

    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def resolve(self, names: list[str] | tuple[str, ...]) -> list[MetricSpec]:
        """Specs for ``names`` plus everything they require, dependencies first."""
        ordered: list[MetricSpec] = []
        seen: set[str] = set()

        def visit(name: str, stack: tuple[str, ...]) -> None:
            if name in seen:
                return
            if name in stack:
                raise ValueError(f"metric dependency cycle: {' -> '.join((*stack, name))}")
            spec = self.get(name)
            for dep in spec.requires:
                visit(dep, (*stack, name))
            seen.add(name)
            ordered.append(spec)

        for name in names:
            visit(name, ())
        return ordered


METRICS = MetricRegistry()
"""The registry every metric module adds itself to."""


def none_found(p: int) -> np.ndarray:
    """(P,) first-step array meaning "no violation"."""
    return np.full(p, -1, dtype=np.int64)
