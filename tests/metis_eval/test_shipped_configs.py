"""Every config shipped in configs/ parses, and every checkpoint it names (but the ablation's, made by it) exists."""

from __future__ import annotations

from pathlib import Path

import pytest

from metis_eval.ablation import load_ablation
from metis_eval.leaderboard import load_leaderboard

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
LEADERBOARDS = sorted(p for p in CONFIGS.glob("*.toml") if p.name != "ablation.toml")


def test_there_are_leaderboard_configs_to_check():
    assert {p.name for p in LEADERBOARDS} >= {"demo.toml", "paper_table.toml", "best_of_n.toml"}


@pytest.mark.parametrize("path", LEADERBOARDS, ids=lambda p: p.name)
def test_a_shipped_leaderboard_config_parses_and_its_checkpoints_exist(path):
    board = load_leaderboard(path)
    assert board.cells()
    for entry in board.entries:
        if entry.checkpoint is not None:
            assert (Path(entry.checkpoint) / "model.safetensors").is_file(), (path.name, entry.name)


def test_the_ablation_config_parses_in_both_forms():
    assert load_ablation(CONFIGS / "ablation.toml").variants
    assert load_ablation(CONFIGS / "ablation.toml", quick=True).quick
