"""Comfort: v2's HC (with logged history), v1's C, and v2's two-frame EC (NAVSIM_SCORING.md 3.8-3.9).

Signals are Savitzky-Golay filtered as NAVSIM does (scipy's ``savgol_filter`` in its default
``interp`` mode, even windows included; here as its matrix, :mod:`scenarios.savgol`, which
agrees with scipy's to 1e-12), rounded to 8 decimals, and compared strictly.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from metrics.registry import METRICS, MetricInput, MetricResult, none_found
from scenarios.savgol import savgol
from scenarios.types import EGO, SIM_DT

LON_ACCEL = (-4.05, 2.40)
LAT_ACCEL = (-4.89, 4.89)
JERK = (-8.37, 8.37)
LON_JERK = (-4.13, 4.13)
YAW_ACCEL = (-1.93, 1.93)
YAW_RATE = (-0.95, 0.95)
SIGNALS = ("lon_accel", "lat_accel", "jerk", "lon_jerk", "yaw_accel", "yaw_rate")

EC_ACCEL, EC_JERK, EC_YAW_RATE, EC_YAW_ACCEL = 0.7, 0.5, 0.1, 0.1
EC_OVERLAP_SHIFT = 5  # steps between the two frames (0.5 s)


def sg(values: np.ndarray, window: int, order: int, deriv: int = 0) -> np.ndarray:
    """Savitzky-Golay along the last axis with NAVSIM's window clamp and 8-decimal rounding."""
    return np.round(savgol(values, min(window, values.shape[-1]), order, deriv, SIM_DT), 8)


def unwrap_headings(headings: np.ndarray) -> np.ndarray:
    """Phase-unwrap along the last axis (nuPlan's rounding rule)."""
    adjust = np.zeros_like(headings)
    adjust[..., 1:] = np.cumsum(np.round(np.diff(headings, axis=-1) / (2 * np.pi)), axis=-1)
    return headings - 2 * np.pi * adjust


def within(values: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    """(P,) whether every sample lies strictly inside ``bounds``."""
    return np.all((values > bounds[0]) & (values < bounds[1]), axis=-1)


def hc_signals(states: np.ndarray) -> dict[str, np.ndarray]:
    """The six v2 comfort signals of (P, N, 11) states.

    Centre-point acceleration follows nuPlan's ``get_acceleration_shifted``, which puts both
    extra terms on x: a_c = (ax + d w^2 + d alpha, ay) with d = 1.461 m.
    """
    d = EGO.rear_axle_to_center
    ax, ay, yaw_rate, yaw_acc = states[..., 5], states[..., 6], states[..., 9], states[..., 10]
    center_ax = ax + d * yaw_rate**2 + d * yaw_acc
    heading = unwrap_headings(states[..., 2])
    lon_accel = sg(center_ax, 8, 2)  # smoothed once: the longitudinal jerk is its derivative
    return {
        "lon_accel": lon_accel,
        "lat_accel": sg(ay, 8, 2),
        "jerk": sg(sg(np.hypot(ax, ay), 8, 2), 15, 2, deriv=1),
        "lon_jerk": sg(lon_accel, 15, 2, deriv=1),
        "yaw_accel": sg(heading, 5, 3, deriv=2),
        "yaw_rate": sg(heading, 5, 2, deriv=1),
    }


def c_signals(states: np.ndarray) -> dict[str, np.ndarray]:
    """The six v1 comfort signals: rear-axle accelerations, window n for accelerations."""
    n = states.shape[-2]
    ax, ay = states[..., 5], states[..., 6]
    heading = unwrap_headings(states[..., 2])
    return {
        "lon_accel": sg(ax, n, 2),
        "lat_accel": sg(ay, n, 2),
        "jerk": sg(sg(np.hypot(ax, ay), 8, 2), n, 2, deriv=1),
        "lon_jerk": sg(sg(ax, 8, 2), n, 2, deriv=1),
        "yaw_accel": sg(heading, 5, 3, deriv=2),
        "yaw_rate": sg(heading, 5, 2, deriv=1),
    }


def comfortable(signals: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """((P,) all signals in bounds, (P, 6) per-signal pass flags)."""
    bounds = dict(zip(SIGNALS, (LON_ACCEL, LAT_ACCEL, JERK, LON_JERK, YAW_ACCEL, YAW_RATE), strict=True))
    flags = np.stack([within(signals[name], bounds[name]) for name in SIGNALS], axis=-1)
    return flags.all(axis=-1), flags


def _comfort_result(signals: dict[str, np.ndarray], offset: int) -> MetricResult:
    ok, flags = comfortable(signals)
    bounds = (LON_ACCEL, LAT_ACCEL, JERK, LON_JERK, YAW_ACCEL, YAW_RATE)
    outside = np.stack(
        [~((signals[n] > b[0]) & (signals[n] < b[1])) for n, b in zip(SIGNALS, bounds, strict=True)]
    ).any(axis=0)
    first = np.where(outside.any(axis=-1), np.argmax(outside, axis=-1) - offset, -1)
    return MetricResult(ok.astype(np.float64), np.where(ok, -1, first), {"signal_ok": flags})


@METRICS.register("hc", values="binary", description="history comfort (v2)")
def history_comfort(inputs: MetricInput) -> MetricResult:
    """HC: the six comfort signals over 14 logged history states plus the 41 simulated ones.

    The 55 samples are treated as evenly spaced at 0.1 s, as NAVSIM does, although the real gap
    between the last history sample (-0.2 s) and t = 0 is 0.2 s. Without history HC is 1.
    """
    world, p = inputs.world, inputs.num_proposals
    worlds = world.worlds(p)
    with_past = world.has_history[worlds]
    value, first = np.ones(p), none_found(p)
    if with_past.any():
        full = np.concatenate([world.history[worlds[with_past]], inputs.states[with_past]], axis=1)
        judged = _comfort_result(hc_signals(full), offset=world.history.shape[1])
        value[with_past], first[with_past] = judged.value, judged.first_step
    return MetricResult(value, first)


@METRICS.register("c", values="binary", description="comfort (v1)")
def comfort_v1(inputs: MetricInput) -> MetricResult:
    """C (v1): the six comfort signals over the 41 simulated states."""
    return _comfort_result(c_signals(inputs.states), offset=0)


@dataclasses.dataclass(frozen=True)
class ExtendedComfort:
    """EC of one pair of consecutive frames.

    Attributes:
        value: (P,) 1.0 if every RMS difference is within its threshold.
        rms: (P, 4) RMS differences of acceleration, jerk, yaw rate, yaw acceleration.
    """

    value: np.ndarray
    rms: np.ndarray


def ec_features(states: np.ndarray) -> np.ndarray:
    """(P, 4, N) EC features: |a| (SG8), its jerk (SG15 of SG8), yaw rate and yaw acceleration (SG5, order 2)."""
    magnitude = sg(np.hypot(states[..., 5], states[..., 6]), 8, 2)
    heading = unwrap_headings(states[..., 2])
    return np.stack(
        [magnitude, sg(magnitude, 15, 2, deriv=1), sg(heading, 5, 2, deriv=1), sg(heading, 5, 2, deriv=2)], axis=1
    )


def extended_comfort(current: np.ndarray, previous: np.ndarray, shift: int = EC_OVERLAP_SHIFT) -> ExtendedComfort:
    """EC between the simulated states of one planner at t0 and t0 - 0.5 s.

    Args:
        current: (P, 41, 11) states simulated from t0.
        previous: (P, 41, 11) states simulated from t0 - shift * 0.1 s.
        shift: Steps between the two starts (5).
    """
    n = current.shape[1]
    a = ec_features(current[:, : n - shift])
    b = ec_features(previous[:, shift:n])
    rms = np.sqrt(np.mean((a - b) ** 2, axis=-1))
    limits = np.array([EC_ACCEL, EC_JERK, EC_YAW_RATE, EC_YAW_ACCEL])
    return ExtendedComfort(np.where(np.all(rms <= limits, axis=-1), 1.0, 0.0), rms)
