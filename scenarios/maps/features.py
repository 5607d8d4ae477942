"""Which scene types each CARLA town can host, without loading the town.

A suite must know every scene's town before generating it, also where py123d is not installed
(listing a shipped suite). ``TOWN_FEATURES`` is the table; :func:`town_features` derives it from
an imported map, and a test checks the two agree on every town.
"""

from __future__ import annotations

from scenarios.types import ScenarioType

_T = ScenarioType

TOWN_FEATURES: dict[str, frozenset[str]] = {
    "Town01": frozenset({"signals"}),
    "Town02": frozenset({"signals"}),
    "Town03": frozenset({"signals", "multilane", "crosswalks", "roundabout"}),
    "Town04": frozenset({"signals", "multilane", "crosswalks"}),
    "Town05": frozenset({"signals", "multilane", "crosswalks"}),
    "Town06": frozenset({"signals", "multilane", "crosswalks"}),
    "Town07": frozenset({"signals", "crosswalks"}),
    "Town10HD": frozenset({"signals", "multilane", "crosswalks"}),
}
"""Per town: ``signals`` (signalised junctions), ``multilane`` (a road lane over 70 m with a
neighbour in its roadblock), ``crosswalks``, ``roundabout``."""

NEEDS: dict[ScenarioType, str | None] = {
    _T.FOLLOWING: None,
    _T.RIGHT_TURN: None,
    _T.UNPROTECTED_LEFT_TURN: None,
    _T.LANE_CHANGE: "multilane",
    _T.CUT_IN: "multilane",
    _T.CROSSING: "crosswalks",
    _T.ROUNDABOUT: "roundabout",
}
"""What a scene type needs of a town (None: any town)."""


def towns_with(scene_type: ScenarioType, towns: tuple[str, ...]) -> tuple[str, ...]:
    """The towns of ``towns`` that can host ``scene_type`` scenes, in the given order.

    Raises:
        KeyError: For a town not in the table or a type towns never have.
    """
    if scene_type not in NEEDS:
        raise KeyError(f"town scenes have types {[t.value for t in NEEDS]}; got {scene_type.value!r}")
    unknown = [t for t in towns if t not in TOWN_FEATURES]
    if unknown:
        raise KeyError(f"unknown towns {unknown}; known: {', '.join(TOWN_FEATURES)}")
    need = NEEDS[scene_type]
    return tuple(t for t in towns if need is None or need in TOWN_FEATURES[t])


def town_features(town) -> frozenset[str]:
    """The features of an imported :class:`~scenarios.maps.opendrive.TownMap`."""
    from scenarios.generation.towns import ROUNDABOUTS, has_neighbour

    found = set()
    if town.signalised:
        found.add("signals")
    if any(not lane.is_intersection and lane.length > 70.0 and has_neighbour(town, lane) for lane in town.lanes):
        found.add("multilane")
    if town.crosswalks:
        found.add("crosswalks")
    if town.name in ROUNDABOUTS:
        found.add("roundabout")
    return frozenset(found)
