"""The Savitzky-Golay matrices against scipy's ``savgol_filter``, the filter NAVSIM's comfort uses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_filter

from scenarios.savgol import savgol, savgol_operator
from scenarios.types import SIM_DT

# (window, order, deriv): comfort's five filters (metrics/comfort.py) and the importer's rates
FILTERS = [(8, 2, 0), (15, 2, 1), (5, 3, 2), (5, 2, 1), (11, 2, 1)]


@pytest.mark.parametrize(("window", "order", "deriv"), FILTERS)
def test_every_length_matches_scipy(window, order, deriv):
    # Every length from the shortest window comfort clamps to (order + 1) to well past a 4 s
    # horizon's 41 frames: odd and even windows, interior rows and both edges, window == n.
    for n in range(order + 1, 130):
        w = min(window, n)
        expected = savgol_filter(np.eye(n), w, order, deriv=deriv, delta=SIM_DT, axis=0)
        got = savgol_operator(n, w, order, deriv, SIM_DT)
        scale = np.abs(expected).max()
        assert np.abs(got - expected).max() <= 1e-12 * scale, (n, w, order, deriv)


def test_filtering_along_any_axis_matches_scipy():
    values = np.random.default_rng(0).normal(size=(6, 40, 7))
    for axis in (0, 1, -1):
        expected = savgol_filter(values, 5, 2, deriv=1, delta=SIM_DT, axis=axis)
        np.testing.assert_allclose(savgol(values, 5, 2, deriv=1, delta=SIM_DT, axis=axis), expected, rtol=0, atol=1e-11)


def test_the_cached_matrix_cannot_be_changed():
    with pytest.raises(ValueError, match="read-only"):
        savgol_operator(20, 5, 2)[0, 0] = 1.0


@pytest.mark.parametrize(
    ("n", "window", "order", "message"),
    [(10, 5, 5, "polyorder must be less than window_length"), (4, 5, 2, r"at most the signal's length.*5 > 4")],
)
def test_what_scipy_refuses_is_refused(n, window, order, message):
    with pytest.raises(ValueError):
        savgol_filter(np.eye(n), window, order, axis=0)
    with pytest.raises(ValueError, match=message):
        savgol_operator(n, window, order)
