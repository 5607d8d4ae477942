"""Temporal ensembling: re-timing a plan, blending, and the per-scene memory (hand-built plans)."""

import numpy as np
import pytest

from agents.metis.consistency import PlanMemory, blend_plans, retime_plan
from scenarios.geometry import to_local

TIMES = 0.5 * np.arange(1, 9)


def _arc(radius: float, speed: float, times: np.ndarray) -> np.ndarray:
    """(len(times), 3) poses on a left-turning circle through the origin, heading 0 at t = 0."""
    angle = speed * times / radius
    return np.stack([radius * np.sin(angle), radius * (1.0 - np.cos(angle)), angle], axis=-1)


def test_a_straight_plan_retimed_is_the_same_drive_from_here():
    previous = np.stack([10.0 * TIMES, np.zeros(8), np.zeros(8)], axis=-1)  # 10 m/s straight on
    moved = retime_plan(previous, np.array([-5.0, 0.0, 0.0]))  # the ego has driven its first 5 m
    np.testing.assert_allclose(moved, previous, atol=1e-12)


def test_a_constant_turn_retimed_continues_the_arc():
    previous = _arc(30.0, 8.0, TIMES)  # planned 0.5 s ago, in that moment's frame
    then = to_local(np.zeros(3), _arc(30.0, 8.0, np.array([0.5]))[0])  # that moment, in today's frame
    expected = to_local(_arc(30.0, 8.0, TIMES + 0.5), _arc(30.0, 8.0, np.array([0.5]))[0])
    np.testing.assert_allclose(retime_plan(previous, then), expected, atol=1e-9)


def test_blending_is_linear_in_position_and_takes_the_short_way_round_in_heading():
    new = np.zeros((8, 3))
    new[:, 2] = 3.1
    previous = np.ones((8, 3))
    previous[:, 2] = -3.1  # 0.083 rad from 3.1 across +-pi, not 6.2 rad the long way
    out = blend_plans(new, previous, 0.25)
    np.testing.assert_allclose(out[:, :2], 0.25)
    np.testing.assert_allclose(np.abs(out[:, 2]), 3.1 + 0.25 * (2 * np.pi - 6.2), atol=1e-12)
    np.testing.assert_allclose(blend_plans(new, previous, 0.0), new, atol=1e-12)


def _history(pose_then: np.ndarray) -> np.ndarray:
    return np.stack([pose_then, pose_then, pose_then, np.zeros(3)])


def test_the_memory_blends_only_a_closed_loop_scene_one_round_later():
    memory = PlanMemory(0.5)
    memory.reset("a", closed_loop=True)
    memory.reset("b", closed_loop=False)
    straight = np.stack([10.0 * TIMES, np.zeros(8), np.zeros(8)], axis=-1)
    first, blended = memory.apply("a", 0.0, _history(np.zeros(3)), straight)
    assert not blended and first is straight
    veer = straight.copy()
    veer[:, 1] = 2.0
    second, blended = memory.apply("a", 0.5, _history(np.array([-5.0, 0.0, 0.0])), veer)
    assert blended
    np.testing.assert_allclose(second[:, 1], 1.0)  # half-way between the old plan and the new
    np.testing.assert_allclose(second[:, 0], straight[:, 0])
    late, blended = memory.apply("a", 1.5, _history(np.zeros(3)), veer)  # a round was skipped
    assert not blended and late is veer
    assert memory.apply("b", 0.5, _history(np.zeros(3)), veer) == (veer, False)  # pseudo: never
    memory.reset("a", closed_loop=True)  # a new drive of the same scene forgets the old one
    assert not memory.apply("a", 2.0, _history(np.zeros(3)), veer)[1]


def test_a_zero_weight_remembers_nothing():
    memory = PlanMemory(0.0)
    memory.reset("a", closed_loop=True)
    assert memory.scenes == {}


@pytest.mark.parametrize("weight", [-0.1, 1.0, 2.0])
def test_the_agent_refuses_a_weight_outside_zero_to_one(weight):
    from agents.metis.agent import MetisAgent

    with pytest.raises(ValueError, match=r"consistency: expected a weight in \[0, 1\)"):
        MetisAgent(consistency=weight)
