"""Score simulated proposals: ego-area flags, then every requested metric in dependency order."""

from __future__ import annotations

import numpy as np

from metrics import collisions, comfort, map_metrics, progress  # noqa: F401 - they register themselves
from metrics.ego_area import EgoArea, compute_ego_area
from metrics.registry import METRICS, MetricInput, MetricRegistry, MetricResult
from metrics.world import ScoringWorld

V2_METRICS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")
V1_METRICS = ("ep_v1", "ttc_v1", "c")
ALL_METRICS = V2_METRICS + V1_METRICS


def validate_states(states: np.ndarray) -> None:
    """Reject simulated states the scorer cannot judge.

    Raises:
        ValueError: For a wrong shape or non-finite values.
    """
    if not isinstance(states, np.ndarray) or states.ndim != 3 or states.shape[2] != 11 or states.shape[1] < 2:
        shape = getattr(states, "shape", type(states).__name__)
        raise ValueError(f"states: expected a float array of shape (proposals, steps, 11), found {shape}")
    if not np.all(np.isfinite(states)):
        raise ValueError("states: expected finite values, found NaN or inf")


def score_proposals(
    states: np.ndarray,
    world: ScoringWorld,
    names: tuple[str, ...] = ALL_METRICS,
    registry: MetricRegistry = METRICS,
) -> tuple[dict[str, MetricResult], EgoArea]:
    """Every metric in ``names`` (and what they need) for (P, 41, 11) simulated states.

    Proposals are scored jointly: EP normalises against the best of them.

    Returns:
        (name -> result, the ego-area flags).
    """
    validate_states(states)
    area = compute_ego_area(states, world)
    results: dict[str, MetricResult] = {}
    for spec in registry.resolve(names):
        results[spec.name] = spec.fn(MetricInput(states, world, area, results))
    return results, area
