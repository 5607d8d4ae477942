"""CityWalker's open-loop waypoint metrics (L2, MAOE, AOE per step, arrival) and their table.

The definitions follow CityWalker's own evaluation code (issue 19): waypoints are in the
agent's frame, in metres, ``H`` of them per sample (5 in CityWalker and in the Metis paper).

- L2 of a sample: the largest Euclidean distance between a predicted waypoint and its
  ground truth (the maximum over the ``H`` steps, not the mean).
- AOE at a step: the angle in degrees between the predicted and the ground-truth waypoint,
  both read as vectors from the agent's origin (arccos of their cosine similarity).
- MAOE of a sample: the largest AOE over the steps; only samples whose last ground-truth
  waypoint lies more than 1 m from the origin count (a walker standing still has no heading
  to be wrong about).
- Arrival accuracy: whether the predicted "arrived" flag equals the truth.

Categories are multi-label (a sample may be ``turn`` and ``crowd``); "Mean" is the unweighted
mean of the six category means and "All" the mean over every sample; each mean ignores the
samples a metric does not count. Aggregation is separate from the per-sample functions, as
for driving.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from scenarios.walking.samples import CATEGORIES  # the paper's column order; defined where samples get them

MAOE_MIN_DISTANCE_M = 1.0
"""A sample counts toward MAOE only when its last ground-truth waypoint is farther than this."""

COSINE_EPS = 1e-8
"""Floor on each vector's norm in the cosine, as torch's ``cosine_similarity`` (2.x): a zero
vector has cosine 0 with anything, so its angle is 90 degrees, even against another zero vector
(a walker standing still, predicted to stand still, is 90 degrees off at that step)."""


def _checked_waypoints(predicted: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    predicted = np.asarray(predicted, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if predicted.ndim != 3 or predicted.shape[-1] != 2 or predicted.shape != truth.shape:
        raise ValueError(
            f"waypoints: expected predicted and truth of one shape (N, H, 2), got {predicted.shape} and {truth.shape}"
        )
    return predicted, truth


def waypoint_l2(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N,) metres: each sample's largest waypoint error.

    Args:
        predicted: (N, H, 2) predicted waypoints, agent frame, metres.
        truth: (N, H, 2) ground-truth waypoints, same frame.
    """
    predicted, truth = _checked_waypoints(predicted, truth)
    return np.linalg.norm(predicted - truth, axis=-1).max(axis=-1)


def step_angles(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N, H) degrees: the angle between each predicted and ground-truth waypoint vector."""
    predicted, truth = _checked_waypoints(predicted, truth)
    dot = (predicted * truth).sum(axis=-1)
    norms = np.maximum(np.linalg.norm(predicted, axis=-1), COSINE_EPS) * np.maximum(
        np.linalg.norm(truth, axis=-1), COSINE_EPS
    )
    cosine = dot / norms
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def maoe_counts(truth: np.ndarray) -> np.ndarray:
    """(N,) bool: samples whose last ground-truth waypoint is more than 1 m away."""
    truth = np.asarray(truth, dtype=np.float64)
    return np.linalg.norm(truth[:, -1], axis=-1) > MAOE_MIN_DISTANCE_M


def maoe(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N,) degrees: each sample's largest AOE; NaN where the sample does not count."""
    worst = step_angles(predicted, truth).max(axis=-1)
    return np.where(maoe_counts(truth), worst, np.nan)


@dataclasses.dataclass(frozen=True)
class WaypointSamples:
    """Per-sample CityWalker metrics for N samples of H waypoints.

    Attributes:
        l2: (N,) metres, the largest waypoint error.
        maoe: (N,) degrees, the largest step angle; NaN where the sample does not count.
        aoe: (N, H) degrees, the angle at each step; NaN rows where MAOE does not count.
        arrival_correct: (N,) float, 1.0 where the arrived flag is right, NaN where either
            flag is unknown.
        categories: (N, 6) bool, membership of each of ``CATEGORIES``.
    """

    l2: np.ndarray
    maoe: np.ndarray
    aoe: np.ndarray
    arrival_correct: np.ndarray
    categories: np.ndarray

    @property
    def num_samples(self) -> int:
        """N, the number of samples."""
        return int(self.l2.shape[0])


def evaluate_waypoints(
    predicted: np.ndarray,
    truth: np.ndarray,
    categories: np.ndarray,
    predicted_arrived: np.ndarray | None = None,
    true_arrived: np.ndarray | None = None,
) -> WaypointSamples:
    """Every per-sample metric at once.

    Args:
        predicted: (N, H, 2) predicted waypoints, agent frame, metres.
        truth: (N, H, 2) ground-truth waypoints.
        categories: (N, 6) bool, one column per ``CATEGORIES`` entry.
        predicted_arrived: (N,) bool, the agent's "arrived" flags, or None if it gives none.
        true_arrived: (N,) bool, the truth, or None.

    Raises:
        ValueError: shapes that do not agree.
    """
    l2 = waypoint_l2(predicted, truth)
    categories = np.asarray(categories, dtype=bool)
    if categories.shape != (l2.shape[0], len(CATEGORIES)):
        raise ValueError(f"categories: expected shape ({l2.shape[0]}, {len(CATEGORIES)}), got {categories.shape}")
    counts = maoe_counts(truth)
    aoe = np.where(counts[:, None], step_angles(predicted, truth), np.nan)
    return WaypointSamples(
        l2=l2,
        maoe=maoe(predicted, truth),
        aoe=aoe,
        arrival_correct=_arrival_correct(predicted_arrived, true_arrived, l2.shape[0]),
        categories=categories,
    )


def _arrival_correct(predicted, truth, num_samples: int) -> np.ndarray:
    if predicted is None or truth is None:
        return np.full(num_samples, np.nan)
    predicted = np.asarray(predicted, dtype=bool)
    truth = np.asarray(truth, dtype=bool)
    if predicted.shape != (num_samples,) or truth.shape != (num_samples,):
        raise ValueError(f"arrived flags: expected shape ({num_samples},), got {predicted.shape} and {truth.shape}")
    return (predicted == truth).astype(np.float64)


def _mean(values: np.ndarray) -> float:
    """The mean of the values that count (not NaN); NaN when none does."""
    counted = values[~np.isnan(values)]
    return float(counted.mean()) if counted.size else math.nan


@dataclasses.dataclass(frozen=True)
class CityWalkTable:
    """One method's row pair of the paper's CityWalker table.

    Attributes:
        l2: metres per column: each of ``CATEGORIES``, then "Mean" and "All".
        maoe: degrees per column, same keys.
        aoe_per_step: (H,) degrees, mean angle at each step over all counted samples.
        arrival_accuracy: fraction of samples with the right arrived flag (NaN when none has one).
        share: fraction of all samples in each category (they overlap: sums may exceed 1).
        num_samples: N.
    """

    l2: dict[str, float]
    maoe: dict[str, float]
    aoe_per_step: tuple[float, ...]
    arrival_accuracy: float
    share: dict[str, float]
    num_samples: int


def aggregate(samples: WaypointSamples) -> CityWalkTable:
    """Category means, their unweighted "Mean" and the all-sample "All"; NaN for an empty column."""
    if samples.num_samples == 0:
        raise ValueError("aggregate: no samples")
    columns = {}
    for metric in ("l2", "maoe"):
        values = getattr(samples, metric)
        per_category = {name: _mean(values[samples.categories[:, k]]) for k, name in enumerate(CATEGORIES)}
        mean = float(np.mean(list(per_category.values())))  # NaN if any category is empty
        columns[metric] = {**per_category, "Mean": mean, "All": _mean(values)}
    return CityWalkTable(
        l2=columns["l2"],
        maoe=columns["maoe"],
        aoe_per_step=tuple(_mean(samples.aoe[:, h]) for h in range(samples.aoe.shape[1])),
        arrival_accuracy=_mean(samples.arrival_correct),
        share={name: float(samples.categories[:, k].mean()) for k, name in enumerate(CATEGORIES)},
        num_samples=samples.num_samples,
    )
