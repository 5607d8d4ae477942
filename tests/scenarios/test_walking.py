"""Walking scenes: the walkable area, paths, pedestrian lights, the crowd and expert, samples."""

import numpy as np
import pytest
import shapely

from scenarios.roadmap import Crosswalk, MapArea, RoadMap, Walkway
from scenarios.suites import load_suite
from scenarios.testing import straight_lane
from scenarios.types import WALKING_TYPES, AgentType, AreaLayer, LightState, ScenarioType
from scenarios.walking import samples as smp
from scenarios.walking import simulate as sim
from scenarios.walking import walkable as wk
from scenarios.walking.scenes import WalkRejected, generate_walk_scene, ground, self_check


def _street() -> RoadMap:
    """Two sidewalks along a 10 m road (y in [-5, 5]), a crosswalk over it at x = 0, 0.4 m curb gaps."""
    lane = straight_lane("a>b>0", 0.0, -40.0, 40.0, width=10.0, light_group=1, is_intersection=True)
    road = MapArea("a>b", AreaLayer.ROADBLOCK, np.array([[-40.0, -5.0], [40.0, -5.0], [40.0, 5.0], [-40.0, 5.0]]))
    north = Walkway("north", np.array([[-40.0, 5.4], [40.0, 5.4], [40.0, 9.0], [-40.0, 9.0]]))
    south = Walkway("south", np.array([[-40.0, -9.0], [40.0, -9.0], [40.0, -5.4], [-40.0, -5.4]]))
    crosswalk = Crosswalk("cw", np.array([[-2.0, -5.0], [2.0, -5.0], [2.0, 5.0], [-2.0, 5.0]]))
    return RoadMap(lanes=(lane,), areas=(road,), crosswalks=(crosswalk,), walkways=(north, south))


def test_the_walkable_area_bridges_curb_gaps_and_holds_the_crosswalk():
    area = wk.walkable_area(_street())
    assert area.geom_type == "Polygon"  # both sidewalks and the crosswalk, one piece
    assert area.contains(shapely.Point(0.0, 5.2)) and area.contains(shapely.Point(0.0, 0.0))
    assert not area.contains(shapely.Point(10.0, 0.0))  # the road away from the crosswalk


def test_a_map_without_walkways_is_refused_by_name():
    with pytest.raises(ValueError, match="no walkways"):
        wk.walkable_area(RoadMap(lanes=(straight_lane("a>b>0", 0.0),), areas=()))


def test_the_shortest_path_crosses_at_the_crosswalk_and_stays_free():
    space = wk.free_space(wk.walkable_area(_street()), [], 0.5)
    grid = wk.make_grid(space, (-20.0, -10.0, 20.0, 10.0))
    start, goal = np.array([-15.0, 7.0]), np.array([15.0, -7.0])
    distance, predecessors = wk.distance_field(grid, start)
    path = wk.string_pull(wk.grid_path(grid, predecessors, grid.cell_of(goal)), space)
    assert space.covers(shapely.LineString(path))
    assert shapely.LineString(path).intersects(shapely.box(-2.0, -1.0, 2.0, 1.0))  # over the crosswalk
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=-1).sum())
    assert length == pytest.approx(distance[grid.cell_of(goal)], rel=0.1)  # string pulling only shortens
    assert length <= distance[grid.cell_of(goal)] + 1e-9
    with pytest.raises(ValueError, match="not in free walkable space"):
        wk.distance_field(grid, np.array([10.0, 0.0]))


def test_pedestrians_see_green_exactly_while_the_straight_traffic_they_cross_has_red():
    states = {1: np.array([LightState.GREEN, LightState.YELLOW, LightState.RED, LightState.RED], dtype=np.int8)}
    assert wk.pedestrian_red(_street(), states, 4)[:, 0].tolist() == [True, True, False, False]
    assert not wk.pedestrian_red(_street(), {}, 4).any()  # a crosswalk with no light is never red


def _walk_scene(crowd, standing=None, red=None, steps=60) -> sim.WalkScene:
    standing = np.zeros((0, 2)) if standing is None else standing
    area = wk.walkable_area(_street())
    path = wk.resample(np.array([[-10.0, 7.0], [10.0, 7.0]]), 0.25)
    vehicles = sim.VehicleBoxes(np.zeros((steps, 0, 5)), np.zeros((steps, 0), bool), np.zeros((steps, 0, 2)))
    crosswalks = tuple(wk.crosswalk_polygons(_street()))
    red = np.zeros((steps, 1), bool) if red is None else red
    return sim.WalkScene(sim.PathWalker(path, 1.3), crowd, standing, vehicles, area, crosswalks, red, steps)


def test_the_expert_walks_its_path_at_its_speed_when_nothing_is_in_the_way():
    log = sim.simulate(_walk_scene(()))
    speed = np.linalg.norm(np.diff(log.expert, axis=0), axis=-1) / sim.SIM_DT
    assert speed[20:40] == pytest.approx(1.3, abs=1e-6)  # after speeding up at 1.5 m/s^2
    assert log.expert_heading[30] == pytest.approx(0.0)


def test_nobody_steps_within_contact_of_anyone_and_the_expert_yields_to_a_person_ahead():
    oncoming = sim.PathWalker(wk.resample(np.array([[10.0, 7.0], [-10.0, 7.0]]), 0.25), 1.3)
    log = sim.simulate(_walk_scene((oncoming,), steps=120))
    gap = np.linalg.norm(log.crowd[:, 0] - log.expert, axis=-1)
    assert gap.min() >= sim.CONTACT_M - 1e-9
    assert log.crowd[-1, 0, 0] < log.expert[-1, 0] - 1.0  # they got past each other (each to its right)


def test_the_expert_waits_at_the_kerb_for_green():
    path = wk.resample(np.array([[0.0, 8.0], [0.0, -8.0]]), 0.25)
    red = np.zeros((80, 1), bool)
    red[:50] = True
    scene = _walk_scene((), steps=80)
    scene = sim.WalkScene(
        sim.PathWalker(path, 1.3), (), scene.standing, scene.vehicles, scene.free, scene.crosswalks, red, 80
    )
    log = sim.simulate(scene)
    inside = shapely.contains_xy(scene.crosswalks[0], log.expert[:, 0], log.expert[:, 1])
    assert not inside[:50].any() and inside[50:].any()


@pytest.fixture(scope="module")
def citywalk_mini():
    return load_suite("citywalk-mini")


def test_citywalk_mini_covers_every_category_and_type(citywalk_mini):
    scenes = list(citywalk_mini.scenarios())
    assert {s.scenario_type for s in scenes} == set(WALKING_TYPES)
    labels = np.array([sample.categories for s in scenes for sample in smp.walk_samples(s)])
    assert len(labels) >= 24
    assert labels.any(axis=0).all(), dict(zip(smp.CATEGORIES, labels.sum(axis=0).tolist(), strict=True))
    assert (labels[:, -1] == ~labels[:, :-1].any(axis=1)).all()  # "other" is exactly "none of the five"


def test_each_shipped_walk_passes_its_self_checks(citywalk_mini):
    base = load_suite("town-mini")
    for scene in citywalk_mini.scenarios():
        base_id = citywalk_mini.row(scene.id)["tag"].removeprefix("on ")
        assert self_check(scene, ground(base.load(base_id))) == [], scene.id
        assert scene.walk is not None and (scene.commands == 3).all()
        people = scene.tracks.agent_type == AgentType.PEDESTRIAN
        assert people.sum() >= 2


def test_samples_are_in_the_walker_frame_and_categories_follow_their_definitions(citywalk_mini):
    scene = citywalk_mini.load(citywalk_mini.scene_ids[0])
    sample = smp.walk_samples(scene)[0]
    pose = scene.ego.states[sample.step, :3]
    world = scene.ego.states[sample.step + 10, :2]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    expected = np.array([[c, s], [-s, c]]) @ (world - pose[:2])
    assert sample.waypoints[0] == pytest.approx(expected)
    assert sample.waypoints.shape == (5, 2)


def test_a_walk_is_deterministic_and_a_driving_map_cannot_host_one(citywalk_mini):
    base = load_suite("town-mini")
    row = citywalk_mini.manifest["scenes"][3]
    scene = generate_walk_scene(
        ScenarioType(row["type"]), row["seed"], row["id"], base.load(row["tag"].removeprefix("on "))
    )
    assert scene.content_hash == row["content_hash"]
    highway = load_suite("mini").load(load_suite("mini").scene_ids[0])
    with pytest.raises(WalkRejected, match="no walkways"):
        generate_walk_scene(ScenarioType.WALK_ALONG, 0, "x", highway)
