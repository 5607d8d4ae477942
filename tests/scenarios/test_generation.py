"""The generator: every family and type, self-checks, determinism, commands, stage-2 variants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from scenarios.generation import checks
from scenarios.generation.generate import SceneRejected, generate_scene
from scenarios.mcap_io import write_scenario
from scenarios.scenario import INSTRUCTIONS
from scenarios.types import DRIVING_TYPES, Command, ScenarioType, SceneKind

pytestmark = pytest.mark.slow  # started first (tests/conftest.py): long, or late in the order

FAMILIES = {"straight_highway", "curved_highway", "merge", "intersection", "t_junction", "roundabout"}


def test_every_type_generates_and_passes_self_checks(generated_scenes):
    assert set(generated_scenes) == set(DRIVING_TYPES)
    for scene_type, scene in generated_scenes.items():
        assert checks.self_check(scene) == [], scene_type
        assert scene.scenario_type is scene_type
        scene.validate()


def test_every_family_passes_self_checks():
    seen = {}
    cases = [
        (ScenarioType.FOLLOWING, "straight_highway"),
        (ScenarioType.FOLLOWING, "curved_highway"),
        (ScenarioType.MERGE, "merge"),
        (ScenarioType.CROSSING, "intersection"),
        (ScenarioType.RIGHT_TURN, "t_junction"),
        (ScenarioType.UNPROTECTED_LEFT_TURN, "t_junction"),
        (ScenarioType.ROUNDABOUT, "roundabout"),
    ]
    for scene_type, family in cases:
        for seed in range(60):
            try:
                scene = generate_scene(scene_type, 9100 + seed, "fam").scenario
            except SceneRejected:
                continue
            if scene.family == family:
                assert checks.self_check(scene) == []
                seen[family] = scene
                break
    assert set(seen) == FAMILIES


def test_generation_is_deterministic(tmp_path):
    for scene_type in (ScenarioType.CUT_IN, ScenarioType.CROSSING):
        seed = _first_good_seed(scene_type)
        a = write_scenario(generate_scene(scene_type, seed, "det").scenario, tmp_path / "a.mcap").read_bytes()
        b = write_scenario(generate_scene(scene_type, seed, "det").scenario, tmp_path / "b.mcap").read_bytes()
        assert a == b


def _first_good_seed(scene_type):
    for seed in range(50):
        try:
            generate_scene(scene_type, 5000 + seed, "probe")
            return 5000 + seed
        except SceneRejected:
            pass
    raise AssertionError(f"no good seed for {scene_type}")


def test_self_checks_catch_each_failure(generated_scenes):
    scene = generated_scenes[ScenarioType.FOLLOWING]
    # Drive the expert off the road.
    states = scene.ego.states.copy()
    states[30:, 1] += 50.0
    off = dataclasses.replace(scene, ego=dataclasses.replace(scene.ego, states=states))
    assert any("drivable" in p for p in checks.self_check(off))
    # Put an agent on top of the ego at the current time.
    t = scene.tracks
    x, y = t.x.copy(), t.y.copy()
    i = scene.current_index
    ego_center = scene.ego.states[i, :2] + 1.461 * np.array(
        [np.cos(scene.ego.states[i, 2]), np.sin(scene.ego.states[i, 2])]
    )
    x[0, i], y[0, i] = ego_center
    valid = t.valid.copy()
    valid[0, i] = True
    hit = dataclasses.replace(scene, tracks=dataclasses.replace(t, x=x, y=y, valid=valid))
    assert any("overlaps the ego at the current time" in p for p in checks.self_check(hit))


def test_red_light_check(generated_scenes):
    scene = generated_scenes[ScenarioType.CROSSING]
    assert checks.first_red_light(scene) is None
    forced = dataclasses.replace(
        scene, lights=dataclasses.replace(scene.lights, states=np.full_like(scene.lights.states, 2))
    )
    entered = any(scene.roadmap.lane(lid).is_intersection for lid in scene.route.lane_ids)
    assert entered and checks.first_red_light(forced) is not None


def test_instruction_comes_from_the_command_only(generated_scenes):
    for scene in generated_scenes.values():
        assert scene.instruction == INSTRUCTIONS[Command(int(scene.commands[scene.current_index]))]
        assert set(np.unique(scene.commands)) <= {0, 1, 2, 3}


def test_turn_commands_match_the_route(generated_scenes):
    left = generated_scenes[ScenarioType.UNPROTECTED_LEFT_TURN]
    right = generated_scenes[ScenarioType.RIGHT_TURN]
    assert Command.LEFT in left.commands and Command.RIGHT not in left.commands
    assert Command.RIGHT in right.commands and Command.LEFT not in right.commands
    assert np.all(generated_scenes[ScenarioType.FOLLOWING].commands == Command.STRAIGHT)


def test_stage2_variants_are_legal_synthetic_starts(generated_scenes):
    for scene in generated_scenes.values():
        assert len(scene.variants) == 5
        start = scene.current_index + 40
        expert = scene.ego.states[start]
        for k, variant in enumerate(scene.variants):
            assert variant.start_index == start
            assert np.hypot(*(variant.ego_state[:2] - expert[:2])) < 6.0
            synthetic = scene.stage2_scenario(k)
            synthetic.validate()
            assert synthetic.kind is SceneKind.SYNTHETIC and synthetic.parent_id == scene.id
            assert synthetic.human_future_poses is None
            assert not synthetic.ego.valid[start + 1 :].any()
            assert checks.first_offroad_step(scene.roadmap, variant.ego_state[None], np.array([True])) is None
            previous = scene.stage2_scenario(k, previous=True)
            previous.validate()
            assert previous.current_index == start - 5


def test_variant_history_moves_rigidly(generated_scenes):
    scene = generated_scenes[ScenarioType.LANE_CHANGE]
    synthetic = scene.stage2_scenario(0)
    start = scene.variants[0].start_index
    a, b = scene.ego.states[: start + 1, :2], synthetic.ego.states[: start + 1, :2]
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(a, axis=0), axis=1), np.linalg.norm(np.diff(b, axis=0), axis=1), atol=1e-5
    )


def test_logged_future_covers_two_stages(generated_scenes):
    for scene in generated_scenes.values():
        assert scene.current_index == 20
        assert scene.num_steps - 1 - scene.current_index >= 90
        assert scene.human_future_poses.shape == (8, 3)


def test_unknown_type_in_recipes_is_an_error():
    with pytest.raises(KeyError):
        generate_scene("teleport", 0, "x")
