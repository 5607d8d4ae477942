"""Leaderboards: entries x suites x modes from a TOML config, resumable, with reports."""

from metis_eval.leaderboard.config import Entry, Leaderboard, LeaderboardConfigError, load_leaderboard
from metis_eval.leaderboard.run import EntryError, run_leaderboard

__all__ = ["Entry", "EntryError", "Leaderboard", "LeaderboardConfigError", "load_leaderboard", "run_leaderboard"]
