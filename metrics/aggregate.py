"""Aggregation, separate from the metrics: PDMS, EPDMS, the human filter, two-stage and closed loop.

Every function here is pure arithmetic over sub-score arrays, as NAVSIM aggregates them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

EPDMS_MULTIPLIERS = ("nc", "dac", "ddc", "tlc")
EPDMS_WEIGHTS = {"ep": 5.0, "ttc": 5.0, "lk": 2.0, "hc": 2.0, "ec": 2.0}
PDMS_MULTIPLIERS = ("nc", "dac")
PDMS_WEIGHTS = {"ep_v1": 5.0, "ttc_v1": 5.0, "c": 2.0}
FILTERABLE = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "ep", "hc")
STAGE2_SIGMA2 = 0.1  # m^2


def _array(value) -> np.ndarray:
    return np.asarray(value, dtype=np.float64)


def epdms(sub: Mapping[str, np.ndarray | float | None]) -> np.ndarray:
    """NAVSIM v2 per-frame EPDMS: NC DAC DDC TLC (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16.

    A missing EC (``None``) drops its weight: the denominator becomes 14.
    """
    mult = np.prod([_array(sub[name]) for name in EPDMS_MULTIPLIERS], axis=0)
    total = sum(w * _array(sub[name]) for name, w in EPDMS_WEIGHTS.items() if sub.get(name) is not None)
    weight = sum(w for name, w in EPDMS_WEIGHTS.items() if sub.get(name) is not None)
    return mult * total / weight


def pdms(sub: Mapping[str, np.ndarray | float]) -> np.ndarray:
    """NAVSIM v1 PDMS: NC DAC (5 EP + 5 TTC + 2 C) / 12 (v1's EP, TTC and C)."""
    mult = np.prod([_array(sub[name]) for name in PDMS_MULTIPLIERS], axis=0)
    return mult * sum(w * _array(sub[name]) for name, w in PDMS_WEIGHTS.items()) / sum(PDMS_WEIGHTS.values())


@dataclasses.dataclass(frozen=True)
class FilterOutcome:
    """The human false-positive filter applied to one agent row.

    Attributes:
        columns: Sub-scores after the filter (what tables show).
        scored: Sub-scores the score is computed from: the filtered ones after NAVSIM's
            2025-09-29 fix, the unfiltered ones before it.
        changed: Names of the columns the filter set to 1.
    """

    columns: dict[str, float]
    scored: dict[str, float]
    changed: tuple[str, ...]


def human_filter(
    agent: Mapping[str, float], human: Mapping[str, float] | None, mode: str = "post_fix"
) -> FilterOutcome:
    """Forgive the agent every sub-metric the logged human also fails with exactly 0.

    Args:
        agent: The agent's sub-scores.
        human: The human drive's sub-scores in the same world, or None (synthetic scenes).
        mode: ``post_fix`` (default, NAVSIM v2.2 after issue #151), ``pre_fix`` (columns change,
            the score does not) or ``off``.
    """
    if mode not in ("post_fix", "pre_fix", "off"):
        raise ValueError(f"human filter mode must be 'post_fix', 'pre_fix' or 'off', got {mode!r}")
    columns = dict(agent)
    changed = []
    if human is not None and mode != "off":
        for name in FILTERABLE:
            if name in columns and name in human and human[name] == 0.0 and columns[name] != 1.0:
                columns[name] = 1.0
                changed.append(name)
    scored = columns if mode == "post_fix" else dict(agent)
    return FilterOutcome(columns, scored, tuple(changed))


def stage2_weights(endpoint: np.ndarray, starts: np.ndarray, sigma2: float = STAGE2_SIGMA2) -> np.ndarray:
    """Gaussian weights of stage-2 starts around the stage-1 plan's end point (v2.1.2+).

    Args:
        endpoint: (2,) the planned last pose of stage 1, world frame.
        starts: (K, 2) initial rear axles of the stage-2 scenes.

    Returns:
        (K,) weights summing to 1; uniform if their sum is ~0 or NaN.
    """
    d2 = np.sum((np.asarray(starts, dtype=np.float64) - endpoint) ** 2, axis=-1)
    w = np.exp(-d2 / (2.0 * sigma2))
    total = w.sum()
    if not np.isfinite(total) or np.isclose(total, 0.0, atol=1e-8):
        return np.full(len(d2), 1.0 / len(d2))
    return w / total


@dataclasses.dataclass(frozen=True)
class TwoStageAggregate:
    """NAVSIM's two-stage numbers for one scene (one mapping row).

    Attributes:
        combined: (G1 + G2) / 2 with G = stage-1 score x weighted stage-2 mean.
        stage_one: Mean of the two stage-1 rows.
        stage_two: Mean of the two weighted stage-2 group means.
        weights_now: Weights of the stage-2 "now" rows.
        weights_prev: Weights of the stage-2 "previous" rows.
    """

    combined: float
    stage_one: float
    stage_two: float
    weights_now: np.ndarray
    weights_prev: np.ndarray


def two_stage(
    orig: float,
    prev: float,
    s2_now: np.ndarray,
    s2_prev: np.ndarray,
    weights_now: np.ndarray,
    weights_prev: np.ndarray,
) -> TwoStageAggregate:
    """Combine stage-1 and weighted stage-2 scores as ``calculate_individual_mapping_scores``."""
    g_now = float(np.sum(weights_now * s2_now) / np.sum(weights_now))
    g_prev = float(np.sum(weights_prev * s2_prev) / np.sum(weights_prev))
    combined = (orig * g_now + prev * g_prev) / 2.0
    return TwoStageAggregate(combined, (orig + prev) / 2.0, (g_now + g_prev) / 2.0, weights_now, weights_prev)


def closed_loop_scene(stage1: float, stage2: float) -> float:
    """Closed-loop scene score: stage 1 x stage 2, NAVSIM's two-stage product."""
    return float(stage1 * stage2)
