"""Closed-loop extended comfort: the overlap follows the replanning interval."""

from __future__ import annotations

import numpy as np


def test_closed_loop_ec_compares_plans_as_far_apart_as_they_were_issued():
    """A plan issued 3 ticks after another must be overlapped with a 3-tick shift, not NAVSIM's 5."""
    from metrics.scoring import plan_pair_ec

    def ramp(issued_at: int) -> np.ndarray:
        states = np.zeros((41, 11))
        t = (np.arange(41) + issued_at) * 0.1
        states[:, 5] = 5.0 * t  # acceleration ramps at 5 m/s^3 in absolute time
        return states

    plans = [ramp(0), ramp(3)]
    assert plan_pair_ec(plans, replan_steps=3) == 1.0
    assert plan_pair_ec(plans, replan_steps=5) == 0.0  # misaligned by 0.2 s: |a| differs by 1 m/s^2
