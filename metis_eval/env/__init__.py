"""The gymnasium environment and its stateless core."""

from metis_eval.env.config import EnvConfig
from metis_eval.env.errors import EpisodeFinishedError, NotResetError, StaleStateError

__all__ = ["EnvConfig", "EpisodeFinishedError", "NotResetError", "StaleStateError"]
