"""CARLA towns: the OpenDRIVE import (py123d), crops, town scene generation and the shipped town-mini."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import shapely

from scenarios import suites
from scenarios.generation.checks import self_check
from scenarios.generation.generate import generate_scene
from scenarios.maps.crop import crop
from scenarios.maps.features import TOWN_FEATURES, town_features, towns_with
from scenarios.maps.opendrive import load_town, turn_of, xodr_path
from scenarios.roadmap import RoadMap
from scenarios.types import AreaLayer, ScenarioType

pytestmark = pytest.mark.slow  # started first (tests/conftest.py): long, or late in the order

pytest.importorskip("py123d", reason="the towns extra: pip install 'metis-eval[towns]'")

SCENE_BYTES_BUDGET = 512 * 1024  # a town scene file, map crop and 12 s of traffic included


@pytest.fixture(scope="module")
def town01():
    return load_town("Town01")


@pytest.fixture(scope="module")
def town_mini():
    return suites.load_suite("town-mini")


def _whole(town) -> RoadMap:
    return RoadMap(town.lanes, town.areas, town.stop_lines, town.crosswalks, town.walkways, town.road_lines)


def test_town01_imports_into_a_valid_map(town01):
    _whole(town01).validate()
    assert len(town01.lanes) == 124  # py123d's 124 lanes, one per lane group in Town01
    assert len(town01.signalised) == 12  # every Town01 junction has lights
    junction = [lane for lane in town01.lanes if lane.is_intersection]
    assert junction and all(lane.light_group >= 0 for lane in junction)
    layers = {area.layer for area in town01.areas}
    assert {AreaLayer.ROADBLOCK, AreaLayer.INTERSECTION} <= layers
    assert town01.walkways and town01.road_lines and not town01.crosswalks  # Town01 paints none


def test_lane_graph_joins_lanes_end_to_start(town01):
    for lane in town01.lanes:
        for succ in lane.successors:
            gap = np.linalg.norm(town01.lane_by_id[succ].centerline[0] - lane.centerline[-1])
            assert gap < 0.5, f"{lane.id} -> {succ}: {gap:.2f} m apart"
            assert lane.id.split(">")[1] == succ.split(">")[0], "a successor starts at the lane's end node"


def _end_direction(lane) -> np.ndarray:
    d = lane.centerline[-1] - lane.centerline[-2]
    return d / np.linalg.norm(d)


def test_opposite_approaches_share_a_light_group(town01):
    lines = town01.stop_lines
    for line in lines:
        assert 0.0 <= line.s <= town01.lane_by_id[line.lane_id].length
        for other in lines:
            if other.light_group // 2 == line.light_group // 2:  # the same junction
                a, b = (_end_direction(town01.lane_by_id[x.lane_id]) for x in (line, other))
                parallel = abs(a[0] * b[1] - a[1] * b[0]) < np.sin(np.pi / 4)
                assert parallel == (other.light_group == line.light_group), (line.id, other.id)


def test_unsignalised_right_of_way_goes_to_the_straight_movement():
    town = load_town("Town03")
    for lane in town.lanes:
        if lane.is_intersection and lane.light_group < 0 and abs(turn_of(lane)) < np.radians(30):
            for other in lane.yields_to:
                assert abs(turn_of(town.lane_by_id[other])) < np.radians(30), "straight yields only to straight"


def test_feature_table_matches_the_imported_towns():
    for name in ("Town01", "Town03", "Town10HD"):
        assert town_features(load_town(name)) == TOWN_FEATURES[name]
    assert towns_with(ScenarioType.ROUNDABOUT, ("Town01", "Town03")) == ("Town03",)


def test_unknown_town_names_the_shipped_ones():
    with pytest.raises(KeyError, match="Town10HD"):
        xodr_path("Town99")


def test_crop_keeps_whole_roadblocks_and_drops_references_out(town01):
    lane = max(town01.lanes, key=lambda x: x.length)
    roadmap = crop(town01, shapely.LineString(lane.centerline), margin=20.0)
    kept = {x.id for x in roadmap.lanes}
    assert lane.id in kept and len(kept) < len(town01.lanes)
    for x in roadmap.lanes:
        assert set(x.successors) | set(x.predecessors) <= kept
        block = [y.id for y in town01.lanes if y.roadblock_id == x.roadblock_id]
        assert set(block) <= kept, "roadblocks are kept whole"


def test_a_town_scene_generates_passes_its_checks_and_is_deterministic():
    made = [generate_scene(ScenarioType.RIGHT_TURN, seed, "t-right", town="Town01") for seed in (11, 11)]
    scenario = made[0].scenario
    assert self_check(scenario) == []
    assert scenario.family == "town:Town01"
    assert made[0].scenario.content_hash == made[1].scenario.content_hash
    route = [scenario.roadmap.lane(i) for i in scenario.route.lane_ids]
    assert any(lane.is_intersection and turn_of(lane) < -np.radians(30) for lane in route), "the route turns right"


def test_town_mini_ships_every_town_type_on_three_towns(town_mini):
    rows = town_mini.manifest["scenes"]
    assert len(rows) >= 24
    assert {row["type"] for row in rows} == {t.value for t in suites.TOWN_TYPES}
    assert {row["family"] for row in rows} == {"town:Town01", "town:Town03", "town:Town10HD"}
    for row in rows:
        assert row["bytes"] <= SCENE_BYTES_BUDGET, f"{row['id']}: {row['bytes']} bytes"
        assert (town_mini.root / row["file"]).stat().st_size == row["bytes"]


def test_town_mini_scenes_carry_lights_walkways_and_pedestrians(town_mini):
    crossings = [i for i in town_mini.scene_ids if "crossing" in i]
    scenario = town_mini.load(crossings[0])
    assert scenario.roadmap.walkways and scenario.roadmap.road_lines and scenario.roadmap.crosswalks
    assert scenario.lights.num_groups > 0
    assert (scenario.tracks.agent_type == 1).any(), "pedestrians on the crosswalks"


def test_town_mini_is_reproducible_from_its_manifest(tmp_path, town_mini):
    suites.generate_suite("town-mini", num_scenes=2, out=tmp_path)
    fresh = json.loads((tmp_path / "town-mini" / "manifest.json").read_text())
    for row in fresh["scenes"]:
        shipped = town_mini.row(row["id"])
        assert row["file_sha256"] == shipped["file_sha256"], row["id"]


def test_town_mini_loads_without_py123d():
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, *a):\n"
        "        if name.split('.')[0] == 'py123d': raise ImportError('blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "from scenarios.suites import load_suite\n"
        "s = load_suite('town-mini')\n"
        "print(len([s.load(i) for i in s.scene_ids]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(len(suites.load_suite("town-mini").scene_ids))


def test_the_camera_texture_paints_sidewalks_and_yellow_lines(town_mini):
    from metis_eval.sensors.camera import SIDEWALK, YELLOW, MapTexture

    scenario = town_mini.load(town_mini.scene_ids[13])
    texture = MapTexture(scenario.roadmap)
    ego = scenario.current_ego_state
    tx, ty = int(np.floor(ego[0] / 64.0)), int(np.floor(ego[1] / 64.0))
    tiles = [texture.tile(tx + dx, ty + dy, 0) for dx in (-1, 0, 1) for dy in (-1, 0, 1)]
    pixels = np.concatenate([t.reshape(-1, 3) for t in tiles])
    for colour in (SIDEWALK, YELLOW):
        assert (pixels == np.array(colour, dtype=np.uint8)).all(axis=1).any(), colour


def test_scene_ids_of_dashed_suite_names_find_their_suite():
    suite, scene_id = suites.find_scene("town-mini-00006-roundabout")
    assert suite.name == "town-mini" and scene_id == "town-mini-00006-roundabout"
    assert suites.find_scene("mini-00003-cut_in")[0].name == "mini"
