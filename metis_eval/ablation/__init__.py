"""Ablations: train variants of Metis on one budget, score them, pair each with the default (``make ablation``)."""

from metis_eval.ablation.config import Ablation, TrainBudget, Variant, load_ablation
from metis_eval.ablation.run import AblationError, prepare, run_ablation, score_variants, train_variants

__all__ = [
    "Ablation",
    "AblationError",
    "TrainBudget",
    "Variant",
    "load_ablation",
    "prepare",
    "run_ablation",
    "score_variants",
    "train_variants",
]
