"""benchmarks/route_offset.py: signed offsets from a route on hand-built geometry."""

import numpy as np
import pytest

from tests.benchmark_scripts import load_benchmark


def _script():
    return load_benchmark("route_offset")


def test_offsets_are_positive_to_the_left_of_the_driving_direction():
    eastward = np.array([[0.0, 0.0], [50.0, 0.0]])
    points = np.array([[10.0, 1.5], [20.0, -0.7], [30.0, 0.0]])
    np.testing.assert_allclose(_script().signed_offsets(eastward, points), [1.5, -0.7, 0.0], atol=1e-12)


def test_offsets_follow_a_right_turn_and_hold_at_the_line_ends():
    # East for 20 m, then south: a right turn. A car that went straight on ends left of the route.
    turn = np.array([[0.0, 0.0], [20.0, 0.0], [20.0, -30.0]])
    points = np.array([[-5.0, 0.4], [20.5, -15.0], [19.0, -30.0]])
    offsets = _script().signed_offsets(turn, points)
    np.testing.assert_allclose(offsets, [0.4, 0.5, -1.0], atol=1e-12)


def test_a_run_without_recordings_is_refused_by_name(tmp_path):
    with pytest.raises(SystemExit, match="no closed-loop recordings"):
        _script().main([str(tmp_path)])
