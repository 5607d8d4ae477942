"""Training data for Metis, built from scenario logs with the environment's own camera."""

from metis_eval.training.data import DataSpec, build_training_data, load_or_build

__all__ = ["DataSpec", "build_training_data", "load_or_build"]
