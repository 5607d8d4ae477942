"""The array drivers reproduce the highway-env drivers they replace (tests/scenarios/reference_reactive.py).

For the same ego trajectory, on every mini scene, positions agree within 1 cm over a 4 s stage
(they agree to the last bit today: the array code rounds as highway-env does, see
docs/design-notes.md). Batching scenes into one fleet changes nothing, and neither does starting
a stage 2 from the states a stage 1 reached.
"""

from __future__ import annotations

import numpy as np
import pytest

from scenarios.reactive import ReactiveTraffic, reactive_rollout, reactive_rollouts, tick_all
from scenarios.suites import load_suite
from scenarios.types import SIM_DT
from tests.scenarios import reference_reactive

pytestmark = pytest.mark.slow  # started first (tests/conftest.py): long, or late in the order

TOLERANCE_M = 0.01


@pytest.fixture(scope="module")
def mini():
    suite = load_suite("mini")
    return [suite.load(i) for i in suite.scene_ids]


def logged_ego(sc) -> np.ndarray:
    return sc.ego.states[sc.current_index : sc.current_index + 41]


def straight_ego(sc) -> np.ndarray:
    """The ego holding its start speed and heading, whatever is in the way."""
    start = sc.ego.states[sc.current_index]
    k = np.arange(41)[:, None] * SIM_DT
    states = np.repeat(start[None], 41, axis=0)
    states[:, 0:2] += k * start[3] * np.array([np.cos(start[2]), np.sin(start[2])])
    return states


def assert_agree(reference, simulated, what: str) -> None:
    assert np.array_equal(reference.valid, simulated.valid), f"{what}: who is present differs"
    both = reference.valid & simulated.valid
    gap = np.hypot(reference.x - simulated.x, reference.y - simulated.y)[both]
    assert gap.size and gap.max() <= TOLERANCE_M, f"{what}: positions differ by up to {gap.max():.3g} m"
    heading = np.abs(np.angle(np.exp(1j * (reference.heading - simulated.heading))))[both]
    assert heading.max() <= 1e-3, f"{what}: headings differ by up to {heading.max():.3g} rad"


@pytest.mark.parametrize(("ego", "offset"), [(logged_ego, 0), (straight_ego, 1)], ids=["logged-ego", "straight-ego"])
def test_array_drivers_agree_with_highway_env_on_town_mini_scenes(ego, offset):
    """The same on the CARLA towns' polyline lanes (scenarios.polyline_lane).

    Each ego on every other scene (the two egos between them cover all of town-mini): the
    highway-env reference is slow, and every town and scenario type is in each half.
    """
    suite = load_suite("town-mini")
    for scene_id in suite.scene_ids[offset::2]:
        sc = suite.load(scene_id)
        states = ego(sc)
        reference = reference_reactive.reactive_rollout(sc, sc.current_index, states)
        simulated = reactive_rollout(sc, sc.current_index, states)
        assert_agree(reference, simulated, f"{sc.id} ({ego.__name__})")


@pytest.mark.parametrize("ego", [logged_ego, straight_ego], ids=["logged-ego", "straight-ego"])
def test_array_drivers_agree_with_highway_env_on_every_mini_scene(mini, ego):
    for sc in mini:
        states = ego(sc)
        reference = reference_reactive.reactive_rollout(sc, sc.current_index, states)
        simulated = reactive_rollout(sc, sc.current_index, states)
        assert_agree(reference, simulated, f"{sc.id} ({ego.__name__})")


def test_one_fleet_of_all_scenes_moves_each_as_alone(mini):
    egos = np.array([straight_ego(sc) for sc in mini])
    together = reactive_rollouts(mini, [sc.current_index for sc in mini], egos)
    for sc, states, batched in zip(mini, egos, together, strict=True):
        alone = reactive_rollout(sc, sc.current_index, states)
        for name in ("x", "y", "heading", "vx", "vy", "valid"):
            assert np.array_equal(getattr(alone, name), getattr(batched, name)), f"{sc.id}: {name} moved"


def test_a_stage_two_continues_from_the_reached_states_as_highway_env_does(mini):
    for sc in mini[::3]:
        states = straight_ego(sc)
        first_ref = reference_reactive.ReactiveTraffic(sc, sc.current_index)
        first = ReactiveTraffic(sc, sc.current_index)
        for state in states[:20]:
            reached_ref, reached = first_ref.tick(state), first.tick(state)
        second_ref = reference_reactive.ReactiveTraffic(sc, sc.current_index + 20, initial=reached_ref)
        second = ReactiveTraffic(sc, sc.current_index + 20, initial=reached)
        for state in states[20:40]:
            frame_ref = second_ref.tick(state)
            (frame,) = tick_all([second], [state])
        assert_agree(frame_ref, frame, f"{sc.id} stage 2")
        assert second.step_index == sc.current_index + 40


def test_a_handle_reports_where_it_is_before_and_after_ticking(mini):
    sc = mini[0]
    traffic = ReactiveTraffic(sc, sc.current_index)
    assert traffic.step_index == sc.current_index and traffic.fleet is None
    assert np.array_equal(traffic.state.x, sc.tracks.at(sc.current_index).x)
    traffic.tick(logged_ego(sc)[0])
    assert traffic.step_index == sc.current_index + 1 and traffic.time_s == pytest.approx(SIM_DT)
