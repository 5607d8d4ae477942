"""Map-based sub-metrics: DAC, DDC, TLC and LK (NAVSIM_SCORING.md 3.2-3.4, 3.7)."""

from __future__ import annotations

import numpy as np
import shapely

from metrics.registry import METRICS, MetricInput, MetricResult, none_found
from metrics.world import ego_centers, ego_polygon

DDC_HORIZON = 10  # steps (1.0 s)
DDC_COMPLIANT = 2.0  # m
DDC_VIOLATION = 6.0  # m
LK_DEVIATION = 0.5  # m
LK_WINDOW = 20  # consecutive steps (2.0 s)


def first_true(mask: np.ndarray) -> np.ndarray:
    """(P,) index of the first True along the last axis, -1 if none."""
    any_ = mask.any(axis=-1)
    return np.where(any_, np.argmax(mask, axis=-1), -1)


@METRICS.register("dac", values="binary", description="drivable area compliance")
def drivable_area_compliance(inputs: MetricInput) -> MetricResult:
    """DAC: 0 if some corner leaves the drivable area at any step (t = 0 included)."""
    bad = inputs.area.non_drivable
    return MetricResult(np.where(bad.any(axis=1), 0.0, 1.0), first_true(bad))


@METRICS.register("ddc", values="ternary", description="driving direction compliance")
def driving_direction_compliance(inputs: MetricInput) -> MetricResult:
    """DDC: off-route distance over any 1 s window; < 2 m -> 1, < 6 m -> 0.5, else 0.

    Distance inside intersections is exempt (v2).
    """
    centers = ego_centers(inputs.states)
    step = np.zeros(centers.shape[:2])
    step[:, 1:] = np.linalg.norm(np.diff(centers, axis=1), axis=-1)
    counted = inputs.area.off_route & ~inputs.area.center_in_intersection
    step = np.where(counted, step, 0.0)
    cumulative = np.concatenate([np.zeros((step.shape[0], 1)), np.cumsum(step, axis=1)], axis=1)
    t = np.arange(step.shape[1])
    window = cumulative[:, t + 1] - cumulative[:, np.maximum(t - DDC_HORIZON, 0)]  # sum of 11 entries
    worst = window.max(axis=1)
    value = np.where(worst < DDC_COMPLIANT, 1.0, np.where(worst < DDC_VIOLATION, 0.5, 0.0))
    first = np.where(value < 1.0, np.argmax(window >= DDC_COMPLIANT, axis=1), -1)
    return MetricResult(value, first, {"max_off_route_m": worst})


@METRICS.register("tlc", values="binary", description="traffic light compliance")
def traffic_light_compliance(inputs: MetricInput) -> MetricResult:
    """TLC: 0 if the ego box touches an on-route connector while its light is red."""
    world = inputs.world
    p, t = inputs.states.shape[:2]
    value, first = np.ones(p), none_found(p)
    if len(world.layers.signalled) == 0:
        return MetricResult(value, first)
    boxes = ego_polygon(inputs.states).reshape(-1)
    ego_idx, connector = shapely.STRtree(world.layers.signalled).query(boxes, predicate="intersects")
    proposal, step = np.divmod(ego_idx, t)
    red = world.red[world.worlds(p)[proposal], step, connector]
    violations = np.zeros((p, t), dtype=bool)
    violations[proposal[red], step[red]] = True
    value = np.where(violations.any(axis=1), 0.0, 1.0)
    return MetricResult(value, first_true(violations))


@METRICS.register("lk", values="binary", description="lane keeping")
def lane_keeping(inputs: MetricInput) -> MetricResult:
    """LK: 0 after 20 consecutive steps (2 s) with the centre over 0.5 m from the centreline.

    Steps inside intersections are skipped without resetting the count.
    """
    centers = ego_centers(inputs.states)
    p, t = centers.shape[:2]
    lines = inputs.world.view.centerlines[inputs.world.worlds(p)]  # (P,) each proposal's centreline
    deviation = shapely.distance(lines[:, None], shapely.points(centers))
    skip = inputs.area.center_in_intersection
    over = (deviation > LK_DEVIATION) & ~skip
    reset = ~skip & ~over
    # count[t]: over-steps since the last reset; skipped steps neither count nor reset.
    cum_over = np.cumsum(over, axis=1)
    t_index = np.broadcast_to(np.arange(t), (p, t))
    last_reset = np.maximum.accumulate(np.where(reset, t_index, -1), axis=1)
    before = np.where(last_reset >= 0, np.take_along_axis(cum_over, np.maximum(last_reset, 0), axis=1), 0)
    violation = (cum_over - before) >= LK_WINDOW
    value = np.where(violation.any(axis=1), 0.0, 1.0)
    return MetricResult(value, first_true(violation), {"max_deviation_m": deviation.max(axis=1)})
