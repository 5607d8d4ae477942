"""CityWalker's waypoint metrics and table, on hand-built cases."""

import math

import numpy as np
import pytest

from metrics.citywalk import CATEGORIES, aggregate, evaluate_waypoints, maoe, maoe_counts, step_angles, waypoint_l2


def _straight(length: float, steps: int = 5) -> np.ndarray:
    return np.stack([np.linspace(length / steps, length, steps), np.zeros(steps)], axis=-1)


def _labels(*names: str) -> np.ndarray:
    return np.array([name in names for name in CATEGORIES])


def test_l2_is_the_largest_waypoint_error_not_the_mean():
    truth = _straight(5.0)[None]
    predicted = truth.copy()
    predicted[0, 2] += [0.0, 3.0]  # one waypoint 3 m off, the others exact
    predicted[0, 4] += [0.0, 0.5]
    assert waypoint_l2(predicted, truth) == pytest.approx([3.0])


def test_angles_are_between_vectors_from_the_origin():
    truth = np.array([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0], [5.0, 0.0]]])
    predicted = np.array([[[1.0, 1.0], [0.0, 2.0], [-3.0, 0.0], [8.0, 0.0], [5.0, -5.0]]])
    assert step_angles(predicted, truth)[0] == pytest.approx([45.0, 90.0, 180.0, 0.0, 45.0])
    assert maoe(predicted, truth) == pytest.approx([180.0])


def test_zero_vectors_are_ninety_degrees_off_like_torch_cosine_similarity():
    torch = pytest.importorskip("torch")
    truth = _straight(5.0)[None]
    assert step_angles(np.zeros_like(truth), truth)[0] == pytest.approx([90.0] * 5)
    assert step_angles(np.zeros_like(truth), np.zeros_like(truth))[0] == pytest.approx([90.0] * 5)
    tiny = np.array([[[1e-5, 0.0], [1e-9, 0.0], [3.0, 4.0], [0.0, 0.0], [-1.0, 1e-3]]])
    other = np.array([[[1e-5, 0.0], [1.0, 0.0], [4.0, 3.0], [1.0, 1.0], [1.0, 0.0]]])
    cosine = torch.nn.functional.cosine_similarity(torch.tensor(tiny), torch.tensor(other), dim=-1)
    expected = np.degrees(np.arccos(np.clip(cosine.numpy(), -1.0, 1.0)))
    assert step_angles(tiny, other)[0] == pytest.approx(expected[0])  # each norm floored on its own


def test_maoe_counts_only_samples_whose_last_truth_is_beyond_one_metre():
    truth = np.stack([_straight(5.0), _straight(1.0), _straight(1.0001)])
    assert maoe_counts(truth).tolist() == [True, False, True]  # exactly 1 m does not count
    values = maoe(truth + [0.0, 0.1], truth)
    assert not math.isnan(values[0]) and math.isnan(values[1]) and not math.isnan(values[2])


def test_the_table_is_multi_label_mean_of_categories_and_all_over_samples():
    truth = np.stack([_straight(5.0)] * 3)
    predicted = truth.copy()
    predicted[0, -1, 1] += 1.0  # sample 0: L2 1 m, labelled turn and crowd
    predicted[1, -1, 1] += 2.0  # sample 1: L2 2 m, turn only
    predicted[2, -1, 1] += 4.0  # sample 2: L2 4 m, every other category
    labels = np.stack([_labels("turn", "crowd"), _labels("turn"), _labels("crossing", "detour", "proximity", "other")])
    table = aggregate(evaluate_waypoints(predicted, truth, labels))
    assert table.l2["turn"] == pytest.approx(1.5)
    assert table.l2["crowd"] == pytest.approx(1.0)
    assert table.l2["crossing"] == table.l2["other"] == pytest.approx(4.0)
    assert table.l2["Mean"] == pytest.approx((1.5 + 4 + 4 + 4 + 1 + 4) / 6)  # unweighted over the six
    assert table.l2["All"] == pytest.approx(7.0 / 3)  # over samples, each once
    assert table.share["turn"] == pytest.approx(2 / 3)


def test_means_ignore_samples_a_metric_does_not_count_and_an_empty_category_is_nan():
    truth = np.stack([_straight(5.0), _straight(0.5)])
    predicted = np.stack([_straight(5.0) + [0.0, 0.0], -_straight(0.5)])  # sample 1 backwards, but short
    labels = np.stack([_labels("turn"), _labels("turn")])
    table = aggregate(evaluate_waypoints(predicted, truth, labels))
    assert table.maoe["turn"] == pytest.approx(0.0)  # the 180-degree short sample does not count
    assert table.maoe["All"] == pytest.approx(0.0)
    assert table.l2["turn"] == pytest.approx(0.5)  # L2 counts every sample: (0 + 1.0) / 2
    assert math.isnan(table.l2["crowd"]) and math.isnan(table.l2["Mean"])
    assert table.aoe_per_step == pytest.approx((0.0,) * 5)


def test_arrival_accuracy_compares_flags_and_is_nan_without_them():
    truth = np.stack([_straight(5.0)] * 4)
    labels = np.stack([_labels("other")] * 4)
    with_flags = evaluate_waypoints(truth, truth, labels, np.array([1, 0, 1, 1], bool), np.array([1, 0, 0, 1], bool))
    assert aggregate(with_flags).arrival_accuracy == pytest.approx(0.75)
    assert math.isnan(aggregate(evaluate_waypoints(truth, truth, labels)).arrival_accuracy)


@pytest.mark.parametrize(
    ("predicted_shape", "labels_shape", "match"),
    [((2, 5, 3), (2, 6), "waypoints"), ((2, 4, 2), (2, 6), "waypoints"), ((2, 5, 2), (2, 5), "categories")],
)
def test_bad_shapes_are_named(predicted_shape, labels_shape, match):
    truth = np.zeros((2, 5, 2))
    with pytest.raises(ValueError, match=match):
        evaluate_waypoints(np.zeros(predicted_shape), truth, np.zeros(labels_shape, bool))
