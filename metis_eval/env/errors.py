"""Lifecycle errors of the environment (typed, as Gymnasium's and Waymax's)."""

from __future__ import annotations

from gymnasium.error import Error, ResetNeeded


class NotResetError(ResetNeeded):
    """``step`` was called before ``reset``."""


class EpisodeFinishedError(Error):
    """``step`` was called after the stage ended (terminated or truncated)."""


class StaleStateError(Error):
    """A state was stepped after another step already moved its reactive traffic on."""
