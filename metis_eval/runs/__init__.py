"""Scoring runs: configs, the results store, local and Ray execution, summaries, verification.

The names below are imported on first use (PEP 562), so that a light module of the package (the
run directory's lock, :mod:`metis_eval.runs.guard`) can be imported before the heavy ones: the
CLI takes a run directory's lock before it imports the harness.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "Execution": "config",
    "ScoreConfig": "config",
    "RunResult": "execute",
    "run": "execute",
    "ResultStore": "store",
    "SceneRow": "store",
    "bootstrap_ci": "summary",
    "summarize": "summary",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
