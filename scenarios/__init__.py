"""The world: map, tracks, traffic lights, scenario logs, kinematics, generation and suites.

Nothing here imports ``metrics``, ``agents`` or ``metis_eval``.
"""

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
