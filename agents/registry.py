"""Agents by name, with "did you mean", plus third-party agents from a file or an entry point.

- ``make_agent("pdm_closed")``: a registered agent;
- ``make_agent("path/to/my_agent.py:MyAgent")``: a class loaded from a file;
- packages may register under the ``metis_eval.agents`` entry-point group.
"""

from __future__ import annotations

import difflib
import importlib.metadata
import importlib.util
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agents.base import SENSORS, Agent

AgentFactory = Callable[..., Agent]
ENTRY_POINT_GROUP = "metis_eval.agents"


class AgentRegistry:
    """An explicit name -> factory map."""

    def __init__(self) -> None:
        self._factories: dict[str, AgentFactory] = {}

    def register(self, name: str, factory: AgentFactory | None = None):
        """Register ``factory`` as ``name`` (usable as a decorator).

        Raises:
            ValueError: If ``name`` is already taken.
        """

        def add(fn: AgentFactory) -> AgentFactory:
            if name in self._factories:
                raise ValueError(f"agent {name!r} is already registered")
            self._factories[name] = fn
            return fn

        return add(factory) if factory is not None else add

    def names(self) -> list[str]:
        """Registered names (entry points included)."""
        self._load_entry_points()
        return sorted(self._factories)

    def make(self, spec: str, **options: Any) -> Agent:
        """Build an agent from a name or ``file.py:ClassName``.

        Raises:
            KeyError: Unknown name, with close matches.
            ValueError: A file spec that cannot be loaded, or an object that is not an agent.
        """
        if ":" in spec and spec.split(":", 1)[0].endswith(".py"):
            agent = _load_from_file(spec)(**options)
        else:
            self._load_entry_points()
            if spec not in self._factories:
                close = difflib.get_close_matches(spec, list(self._factories), n=3)
                hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
                raise KeyError(f"unknown agent {spec!r}{hint} Known agents: {', '.join(sorted(self._factories))}")
            agent = self._factories[spec](**options)
        _check_agent(agent, spec)
        return agent

    def _load_entry_points(self) -> None:
        for point in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            if point.name not in self._factories:
                self._factories[point.name] = point.load()


def _load_from_file(spec: str) -> AgentFactory:
    path_text, class_name = spec.rsplit(":", 1)
    path = Path(path_text)
    if not path.is_file():
        raise ValueError(f"agent file {path} does not exist (from {spec!r})")
    module_spec = importlib.util.spec_from_file_location(f"metis_eval_user_agent_{path.stem}", path)
    if module_spec is None or module_spec.loader is None:
        raise ValueError(f"cannot import {path} as a Python module")
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    if not hasattr(module, class_name):
        found = [n for n in dir(module) if not n.startswith("_")]
        raise ValueError(f"{path} has no {class_name!r}; it defines {found}")
    return getattr(module, class_name)


def _check_agent(agent: object, spec: str) -> None:
    missing = [attr for attr in ("name", "sensors", "reset", "act", "act_batch") if not hasattr(agent, attr)]
    if missing:
        raise ValueError(f"{spec!r} built a {type(agent).__name__}, which lacks {missing} of the Agent protocol")
    unknown = set(agent.sensors) - SENSORS
    if unknown:
        raise ValueError(f"agent {spec!r} asks for unknown sensors {sorted(unknown)}; known: {sorted(SENSORS)}")


AGENTS = AgentRegistry()


def make_agent(spec: str, **options: Any) -> Agent:
    """Build an agent by name or file spec (see module docstring)."""
    import agents.baselines  # noqa: F401 - registers the built-in agents

    return AGENTS.make(spec, **options)
