"""Scoring runs: configs, the results store, local and Ray execution, summaries, verification."""

from metis_eval.runs.config import Execution, ScoreConfig
from metis_eval.runs.execute import RunResult, run
from metis_eval.runs.store import ResultStore, SceneRow
from metis_eval.runs.summary import bootstrap_ci, summarize

__all__ = ["Execution", "ResultStore", "RunResult", "SceneRow", "ScoreConfig", "bootstrap_ci", "run", "summarize"]
