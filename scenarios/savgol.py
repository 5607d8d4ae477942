"""Savitzky-Golay filtering as a matrix: scipy's ``savgol_filter`` in its ``interp`` mode, numpy only.

The filter is linear, so on signals of length ``n`` it is an ``(n, n)`` matrix: interior rows
hold the window's least-squares weights, and the first and last ``window // 2`` rows evaluate
the polynomial fitted to the first and last window, as scipy's ``interp`` mode does (even
windows included, whose fit is evaluated half a sample after the centre row, as scipy does).
Applying it is one matrix product.

Why not ``scipy.signal.savgol_filter`` itself: importing ``scipy.signal`` costs 0.5-1 s of
a 2-core machine's CPU (it imports ``scipy.stats``, ``scipy.interpolate`` and wraps every
function for other array libraries), paid by every process that starts a run's workers (its
fork server) and every Ray actor, for a filter that scoring builds from a few small
least-squares fits. The matrices agree with scipy's to 1e-12 relative on every length and
filter the project uses (``tests/scenarios/test_savgol.py``), and NAVSIM's comfort rounds the
filtered signals to 8 decimals.
"""

from __future__ import annotations

import functools
import math

import numpy as np


@functools.lru_cache(maxsize=64)
def savgol_operator(n: int, window: int, order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """The ``(n, n)`` matrix of ``savgol_filter(x, window, order, deriv, delta, mode="interp")`` along a length-n axis.

    Args:
        n: Signal length (samples).
        window: Window length (samples), at most ``n``.
        order: Polynomial order, less than ``window``.
        deriv: Derivative order (0: smoothing).
        delta: Sample spacing (s); derivatives are per ``delta ** deriv``.

    Returns:
        (n, n) float64, read-only (it is cached): ``filtered = operator @ signal``.

    Raises:
        ValueError: As scipy does, where ``order >= window`` or ``window > n``.
    """
    if order >= window:
        raise ValueError(f"polyorder must be less than window_length (polyorder {order}, window_length {window})")
    if window > n:
        raise ValueError(f"window_length must be at most the signal's length in 'interp' mode ({window} > {n})")
    half = window // 2
    operator = np.zeros((n, n))
    # Interior: the fit's value at the window's centre (half a sample past it for an even window,
    # scipy's convolution origin), the window starting (window - 1) // 2 samples before the row.
    centre = half - 0.5 if window % 2 == 0 else float(half)
    weights = _fit_matrix(np.arange(window) - centre, np.zeros(1), order, deriv)[0]
    start = (window - 1) // 2
    for row in range(half, n - half):
        operator[row, row - start : row - start + window] = weights
    samples = np.arange(window, dtype=float)
    operator[:half, :window] = _fit_matrix(samples, samples[:half], order, deriv)
    operator[n - half :, n - window :] = _fit_matrix(samples, samples[window - half :], order, deriv)
    operator /= delta**deriv
    operator.flags.writeable = False
    return operator


def _fit_matrix(fit_at: np.ndarray, evaluate_at: np.ndarray, order: int, deriv: int) -> np.ndarray:
    """(E, W): the ``deriv``-th derivative at ``evaluate_at`` of the least-squares polynomial through ``fit_at``."""
    powers = np.arange(order + 1)
    coefficients = np.linalg.pinv(fit_at[:, None] ** powers)  # (order + 1, W): samples -> polynomial
    kept = powers[deriv:]
    # The deriv-th derivative of t^k is k!/(k - deriv)! t^(k - deriv).
    falling = np.array([math.perm(int(k), deriv) for k in kept], dtype=float)
    basis = falling * evaluate_at[:, None] ** (kept - deriv)
    return basis @ coefficients[deriv:]


def savgol(
    values: np.ndarray, window: int, order: int, deriv: int = 0, delta: float = 1.0, axis: int = -1
) -> np.ndarray:
    """``scipy.signal.savgol_filter(values, window, order, deriv, delta, axis, mode="interp")``, as a matrix product."""
    values = np.asarray(values, dtype=float)
    moved = np.moveaxis(values, axis, -1)
    filtered = moved @ savgol_operator(moved.shape[-1], window, order, deriv, delta).T
    return np.moveaxis(filtered, -1, axis)
