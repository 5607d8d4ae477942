"""The world: map, tracks, traffic lights, scenario logs, kinematics, generation and suites.

Nothing here imports ``metrics``, ``agents`` or ``metis_eval``.

The names below are imported from their modules on first access (PEP 562): importing any
``scenarios.*`` module runs this file first, and ``scenarios.suites`` (what ``metis-eval
scenarios list`` reads) must not pay for numpy and the scenario types.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from scenarios.logs import EgoLog, Tracks, TrafficLights
    from scenarios.roadmap import Crosswalk, Lane, LaneShape, MapArea, RoadMap, StopLine
    from scenarios.scenario import Route, Scenario, Stage2Variant, WalkTask, instruction_for
    from scenarios.types import (
        EGO,
        SIM_DT,
        AgentType,
        AreaLayer,
        Command,
        LightState,
        ScenarioType,
        SceneKind,
        StateIndex,
        VehicleParameters,
    )
    from scenarios.validation import ValidationError

_MODULES = {
    "scenarios.logs": ("EgoLog", "Tracks", "TrafficLights"),
    "scenarios.roadmap": ("Crosswalk", "Lane", "LaneShape", "MapArea", "RoadMap", "StopLine"),
    "scenarios.scenario": ("Route", "Scenario", "Stage2Variant", "WalkTask", "instruction_for"),
    "scenarios.types": (
        "EGO",
        "SIM_DT",
        "AgentType",
        "AreaLayer",
        "Command",
        "LightState",
        "ScenarioType",
        "SceneKind",
        "StateIndex",
        "VehicleParameters",
    ),
    "scenarios.validation": ("ValidationError",),
}
_HOME = {name: module for module, names in _MODULES.items() for name in names}

__all__ = [
    "EGO",
    "SIM_DT",
    "AgentType",
    "AreaLayer",
    "Command",
    "Crosswalk",
    "EgoLog",
    "Lane",
    "LaneShape",
    "LightState",
    "MapArea",
    "RoadMap",
    "Route",
    "Scenario",
    "ScenarioType",
    "SceneKind",
    "Stage2Variant",
    "StateIndex",
    "StopLine",
    "Tracks",
    "TrafficLights",
    "ValidationError",
    "VehicleParameters",
    "WalkTask",
    "instruction_for",
]


def __getattr__(name: str) -> Any:
    """A name of ``__all__``, imported from its module on first access and then kept."""
    if name not in _HOME:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_HOME[name]), name)
    globals()[name] = value
    return value
