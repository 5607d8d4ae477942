"""Every validation error path names the field, what was expected and what was found."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scenarios import codec
from scenarios.logs import EgoLog, TrafficLights
from scenarios.mcap_io import header_dict
from scenarios.roadmap import LaneShape
from scenarios.scenario import Route
from scenarios.testing import make_tracks, world_w_scenario
from scenarios.validation import ValidationError


@pytest.fixture
def scene():
    return world_w_scenario(
        boxes=[{"x": 20.0, "y": 0.0, "vx": 5.0}, {"x": 40.0, "y": 3.5}], with_light=True, variants=2
    )


def test_valid_scene_passes(scene):
    scene.validate()


def _expect(error_field: str, fn):
    with pytest.raises(ValidationError) as info:
        fn()
    assert info.value.field.startswith(error_field), info.value.field
    assert "expected" in str(info.value) and "found" in str(info.value)
    return info.value


def test_wrong_shape(scene):
    bad = dataclasses.replace(scene.tracks, x=scene.tracks.x[:, :-1])
    err = _expect("Tracks.x", lambda: bad.validate(scene.num_steps))
    assert "(2, 121)" in err.expected and "(2, 120)" in err.found


def test_wrong_dtype(scene):
    bad = dataclasses.replace(scene.tracks, x=scene.tracks.x.astype(np.float32))
    err = _expect("Tracks.x", lambda: bad.validate(scene.num_steps))
    assert "float64" in err.expected and "float32" in err.found


def test_nan_is_rejected_with_its_index(scene):
    states = scene.ego.states.copy()
    states[7, 3] = np.nan
    err = _expect("EgoLog.states", lambda: EgoLog(states, scene.ego.valid).validate())
    assert "finite" in err.expected and "(7, 3)" in err.found


def test_inf_in_lane_geometry(scene):
    lane = scene.roadmap.lanes[0]
    bad = dataclasses.replace(lane, centerline=np.array([[0.0, 0.0], [np.inf, 0.0]]))
    _expect(f"Lane[{lane.id}].centerline", bad.validate)


def test_missing_field_when_decoding():
    data = codec.route_to_dict(world_w_scenario().route)
    del data["lane_ids"]
    err = _expect("route.lane_ids", lambda: codec.route_from_dict(data))
    assert "missing" in err.found


def test_missing_field_in_header():
    header = header_dict(world_w_scenario())
    del header["num_steps"]
    from scenarios.mcap_io import _build

    err = _expect(
        "header.num_steps",
        lambda: _build(
            {"/scenario/header": [header], "/scenario/map": [{}], "/scenario/agents": [{}], "/scenario/variants": [{}]}
        ),
    )
    assert "missing" in err.found


def test_invalid_entries_must_be_zero(scene):
    valid = scene.tracks.valid.copy()
    valid[0, 5] = False
    bad = dataclasses.replace(scene.tracks, valid=valid)
    err = _expect("Tracks.x", lambda: bad.validate(scene.num_steps))
    assert "(0, 5)" in err.found


def test_heading_must_be_wrapped(scene):
    heading = scene.tracks.heading.copy()
    heading[1, 3] = 4.0
    _expect("Tracks.heading", lambda: dataclasses.replace(scene.tracks, heading=heading).validate(scene.num_steps))


def test_unknown_agent_type():
    tracks = make_tracks([{"x": 0.0, "y": 0.0}], 10)
    bad = dataclasses.replace(tracks, agent_type=np.array([9], dtype=np.int8))
    err = _expect("Tracks.agent_type", lambda: bad.validate(10))
    assert "9" in err.found


def test_duplicate_track_ids():
    tracks = make_tracks([{"x": 0.0, "y": 0.0}, {"x": 10.0, "y": 0.0}], 10)
    _expect("Tracks.ids", lambda: dataclasses.replace(tracks, ids=np.array([3, 3])).validate(10))


def test_nonpositive_size():
    tracks = make_tracks([{"x": 0.0, "y": 0.0}], 10)
    _expect("Tracks.length", lambda: dataclasses.replace(tracks, length=np.array([0.0])).validate(10))


def test_light_state_values(scene):
    states = scene.lights.states.copy()
    states[0, 0] = 7
    _expect("TrafficLights.states", lambda: TrafficLights(scene.lights.group_ids, states).validate(scene.num_steps))


def test_lane_shape_kind_and_params():
    _expect("LaneShape.kind", LaneShape("spiral", ()).validate)
    err = _expect("LaneShape.params", LaneShape("straight", (0.0, 1.0)).validate)
    assert "4 numbers" in err.expected


def test_dangling_lane_reference(scene):
    lane = dataclasses.replace(scene.roadmap.lanes[0], successors=("nowhere>x>0",))
    roadmap = dataclasses.replace(scene.roadmap, lanes=(lane, *scene.roadmap.lanes[1:]))
    err = _expect(f"Lane[{lane.id}].successors", roadmap.validate)
    assert "nowhere" in err.found


def test_route_must_reference_map(scene):
    route = Route(("a>b",), ("missing>lane>0",), scene.route.centerline)
    _expect("Route.lane_ids", lambda: route.validate(scene.roadmap))


def test_scenario_level_checks(scene):
    _expect("Scenario.current_index", lambda: dataclasses.replace(scene, current_index=500).validate())
    _expect("Scenario.parent_id", lambda: dataclasses.replace(scene, parent_id="orphan").validate())
    _expect(
        "Scenario.commands", lambda: dataclasses.replace(scene, commands=scene.commands.astype(np.int64)).validate()
    )
    _expect("Scenario.scenario_type", lambda: dataclasses.replace(scene, scenario_type="following").validate())


def test_variant_start_must_be_inside_the_log(scene):
    variant = dataclasses.replace(scene.variants[0], start_index=999)
    _expect("Stage2Variant", lambda: dataclasses.replace(scene, variants=(variant,)).validate())


def test_wrong_container_type(scene):
    _expect("Tracks.x", lambda: dataclasses.replace(scene.tracks, x=scene.tracks.x.tolist()).validate(scene.num_steps))
    _expect("Scenario.tracks", lambda: dataclasses.replace(scene, tracks=None).validate())


def test_validation_error_is_a_value_error():
    assert issubclass(ValidationError, ValueError)


def test_content_hash_is_stable_and_sensitive(scene):
    same = world_w_scenario(
        boxes=[{"x": 20.0, "y": 0.0, "vx": 5.0}, {"x": 40.0, "y": 3.5}], with_light=True, variants=2
    )
    assert scene.content_hash == same.content_hash
    x = scene.tracks.x.copy()
    x[0, 0] += 1e-9
    moved = dataclasses.replace(scene, tracks=dataclasses.replace(scene.tracks, x=x))
    assert moved.content_hash != scene.content_hash
    assert dataclasses.replace(scene, instruction="Go.").content_hash != scene.content_hash


def test_content_hash_known_value():
    # Pins the canonical encoding: a change here changes every manifest and must bump versions.
    assert world_w_scenario().content_hash == KNOWN_HASH


KNOWN_HASH = "8fc424b29910e0b70d8e69d4d6b74a933c83c4c7aa70d4500a91fbc5eb533913"
