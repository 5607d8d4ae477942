"""EP, ego progress along the route centreline, normalised jointly (NAVSIM_SCORING.md 3.5).

All proposals of one scoring call are normalised together: for an agent that is the
PDM-Closed reference plus the agent's plan.
"""

from __future__ import annotations

import numpy as np
import shapely

from metrics.registry import METRICS, MetricInput, MetricResult, none_found
from metrics.world import ego_centers

PROGRESS_THRESHOLD = 5.0  # m; below it progress is not judged (strict comparison)


def raw_progress(inputs: MetricInput) -> np.ndarray:
    """(P,) metres gained along each proposal's centreline between t = 0 and t = 4 s (never negative)."""
    centers = ego_centers(inputs.states[:, [0, -1]])
    lines = inputs.world.view.centerlines[inputs.world.worlds(inputs.num_proposals)]
    start = shapely.line_locate_point(lines, shapely.points(centers[:, 0]))
    end = shapely.line_locate_point(lines, shapely.points(centers[:, 1]))
    return np.maximum(0.0, end - start)


def normaliser(inputs: MetricInput, weighted: np.ndarray, floor: np.ndarray | None) -> np.ndarray:
    """(P,) EP's normaliser of each proposal: the best weighted progress in its world (and its floor)."""
    world = inputs.world
    norm = np.zeros(world.num_worlds) if floor is None else np.array(floor, dtype=np.float64)
    worlds = world.worlds(inputs.num_proposals)
    np.maximum.at(norm, worlds, weighted)
    return norm[worlds]


def _product(inputs: MetricInput, names: tuple[str, ...]) -> np.ndarray:
    product = np.ones(inputs.num_proposals)
    for name in names:
        product = product * inputs.results[name].value
    return product


@METRICS.register("ep", values="unit", requires=("nc", "dac", "ddc", "tlc"), description="ego progress (v2)")
def ego_progress(inputs: MetricInput) -> MetricResult:
    """EP (v2): raw progress over the best multiplier-weighted progress, clipped to [0, 1]."""
    raw = raw_progress(inputs)
    norm = normaliser(inputs, raw * _product(inputs, ("nc", "dac", "ddc", "tlc")), inputs.world.ep_floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.where(norm > PROGRESS_THRESHOLD, np.clip(raw / norm, 0.0, 1.0), 1.0)
    return MetricResult(value, none_found(len(raw)), {"raw_progress_m": raw, "normaliser_m": norm})


@METRICS.register("ep_v1", values="unit", requires=("nc", "dac"), description="ego progress (v1, masked numerator)")
def ego_progress_v1(inputs: MetricInput) -> MetricResult:
    """EP (v1): progress masked by NC * DAC in the numerator too."""
    raw = raw_progress(inputs)
    masked = raw * _product(inputs, ("nc", "dac"))
    norm = normaliser(inputs, masked, inputs.world.ep_floor_v1)
    fallback = np.where(_product(inputs, ("nc", "dac")) > 0.0, 1.0, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.where(norm > PROGRESS_THRESHOLD, masked / norm, fallback)
    return MetricResult(value, none_found(len(raw)), {"raw_progress_m": raw, "normaliser_m": norm})
