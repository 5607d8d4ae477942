"""The model's ego input: z-scores, and columns that never varied in training."""

import numpy as np

from agents.metis.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from agents.metis.normalization import STD_FLOOR, NormStats, ego_vector, fit_stats


def _stats(ego_mean, ego_std) -> NormStats:
    return NormStats(
        np.asarray(ego_mean, dtype=np.float64),
        np.asarray(ego_std, dtype=np.float64),
        np.zeros((8, 3)),
        np.ones((8, 3)),
        np.zeros(4),
        np.ones(4),
    )


def test_varying_columns_are_z_scored_and_the_command_one_hot():
    stats = _stats([10.0, 0.0, 0.0, 0.0], [5.0, 0.5, 2.0, 1.0])
    ego = ego_vector(np.array([[20.0, 0.25]]), np.array([[-1.0, 3.0]]), np.array([2]), stats)
    np.testing.assert_allclose(ego, [[0, 0, 1, 0, 2.0, 0.5, -0.5, 3.0]])


def test_a_column_constant_in_training_enters_as_its_training_value():
    # Every generated drive has a lateral velocity of exactly 0; a real log's few cm/s of
    # sideslip, divided by the floored std, read as -40 standard deviations before.
    velocity = np.zeros((64, 2))
    velocity[:, 0] = np.linspace(2.0, 20.0, 64)
    acceleration = np.random.default_rng(0).normal(size=(64, 2))
    stats = fit_stats(velocity, acceleration, np.zeros((64, 8, 3)), np.zeros((64, 4, 1, 2, 2)))
    assert stats.ego_std[1] == STD_FLOOR
    ego = ego_vector(np.array([[8.23, -0.04]]), np.array([[-1.04, 0.08]]), np.array([1]), stats)
    assert ego[0, 5] == 0.0
    np.testing.assert_allclose(ego[0, 4], (8.23 - stats.ego_mean[0]) / stats.ego_std[0])


def test_the_shipped_checkpoint_never_saw_a_lateral_velocity():
    stats = load_checkpoint(DEFAULT_CHECKPOINT).stats
    assert stats.ego_std[1] <= STD_FLOOR
    assert np.all(stats.ego_std[[0, 2, 3]] > 0.1)
