"""Closed-loop walking outcomes on hand-built geometry."""

import numpy as np
import pytest
import shapely

from metrics.walking import (
    WalkWorld,
    arrival_step,
    disc_hits_boxes,
    disc_hits_discs,
    outside_walkable,
    red_entries,
    walk_outcome,
)


def _walk(steps: int = 11) -> np.ndarray:
    return np.stack([np.linspace(0.0, 10.0, steps), np.zeros(steps)], axis=-1)  # 1 m per step along x


def test_arrival_is_the_first_step_within_the_radius():
    assert arrival_step(_walk(), np.array([10.0, 0.0]), radius=2.0) == 8
    assert arrival_step(_walk(), np.array([10.0, 5.0]), radius=2.0) is None


def test_discs_touching_is_not_a_collision_overlap_is():
    walker = np.zeros((2, 2))
    others = np.array([[[0.6, 0.0]], [[0.59, 0.0]]])  # radii 0.3 + 0.3: touching, then overlapping
    hits = disc_hits_discs(walker, others, np.array([0.3]), np.ones((2, 1), bool), radius=0.3)
    assert hits.tolist() == [False, True]
    assert not disc_hits_discs(walker, others, np.array([0.3]), np.zeros((2, 1), bool), radius=0.3).any()


def test_disc_against_an_oriented_box_uses_the_box_frame():
    box = np.array([0.0, 0.0, np.pi / 2, 4.0, 2.0])  # 4 m long along y, 2 m wide along x
    walker = np.array([[1.25, 0.0], [0.0, 2.25], [0.0, 2.35], [1.25, 2.25]])
    hits = disc_hits_boxes(walker, np.broadcast_to(box, (4, 1, 5)), np.ones((4, 1), bool), radius=0.3)
    # 0.25 m from the long side, 0.25 m past the end, 0.35 m past the end, and near a corner
    # ((0.25, 0.25) beyond the corner (1, 2): 0.354 m away)
    assert hits.tolist() == [True, True, False, False]


def test_outside_walkable_counts_the_boundary_as_inside():
    sidewalk = shapely.box(0.0, -1.0, 5.0, 1.0)
    assert outside_walkable(_walk(), sidewalk).tolist() == [False] * 6 + [True] * 5


def test_red_crossing_is_stepping_in_on_red_not_being_caught_by_it():
    crosswalk = shapely.box(2.5, -2.0, 4.5, 2.0)  # steps 3 and 4 are inside
    red_from_4 = np.zeros((11, 1), bool)
    red_from_4[4:] = True
    assert not red_entries(_walk(), [crosswalk], red_from_4).any()  # entered at 3 on green
    red_at_3 = np.zeros((11, 1), bool)
    red_at_3[3] = True
    assert red_entries(_walk(), [crosswalk], red_at_3).tolist() == [False] * 3 + [True] + [False] * 7


def _world(**changes) -> WalkWorld:
    steps = 11
    world = dict(
        target=np.array([10.0, 0.0]),
        people=np.full((steps, 1, 2), 50.0),
        people_radii=np.array([0.3]),
        people_valid=np.ones((steps, 1), bool),
        vehicles=np.zeros((steps, 0, 5)),
        vehicles_valid=np.zeros((steps, 0), bool),
        obstacles=np.zeros((0, 5)),
        walkable=shapely.box(-1.0, -2.0, 11.0, 2.0),
        crosswalks=[],
        crosswalk_red=np.zeros((steps, 0), bool),
    )
    return WalkWorld(**{**world, **changes})


def test_a_clean_walk_succeeds_and_each_event_is_reported_at_its_first_step():
    assert walk_outcome(_walk(), _world()).success
    late = walk_outcome(_walk(), _world(), max_steps=8)
    assert not late.arrived and late.safe and late.final_distance_m == pytest.approx(0.0)
    people = np.full((11, 1, 2), 50.0)
    people[5:, 0] = [5.0, 0.2]
    blocked = walk_outcome(_walk(), _world(people=people, obstacles=np.array([[7.0, 0.0, 0.0, 1.0, 1.0]])))
    assert blocked.arrived and not blocked.safe and not blocked.success
    assert (blocked.person_collision_step, blocked.obstacle_collision_step) == (5, 7)
    assert blocked.vehicle_collision_step is None and blocked.off_walkable_step is None


def test_world_with_the_wrong_number_of_steps_is_named():
    with pytest.raises(ValueError, match=r"WalkWorld\.people"):
        walk_outcome(_walk(), _world(people=np.zeros((3, 1, 2))))
