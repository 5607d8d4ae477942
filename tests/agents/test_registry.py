"""The agent registry: names with "did you mean", file specs, protocol checks; PDM-Closed as an agent."""

from __future__ import annotations

import numpy as np
import pytest

from agents import AGENTS, EgoStatus, Observation, Privileged, Trajectory, make_agent
from agents.registry import AgentRegistry
from metrics.scoring import score_frame
from scenarios.suites import load_suite


def test_unknown_agent_suggests_a_name():
    with pytest.raises(KeyError, match="did you mean 'pdm_closed'"):
        make_agent("pdm_clsoed")


def test_duplicate_registration_fails():
    registry = AgentRegistry()
    registry.register("x", lambda: None)
    with pytest.raises(ValueError, match="already registered"):
        registry.register("x", lambda: None)


def test_agent_from_a_file(tmp_path):
    path = tmp_path / "my_agent.py"
    path.write_text(
        "import numpy as np\n"
        "from agents import BaseAgent, Trajectory\n"
        "class Straight(BaseAgent):\n"
        "    name = 'straight'\n"
        "    def act(self, observation):\n"
        "        return Trajectory(np.array([[2.0 * k, 0.0, 0.0] for k in range(1, 9)]))\n"
    )
    agent = make_agent(f"{path}:Straight")
    assert agent.name == "straight"
    with pytest.raises(ValueError, match="has no 'Missing'"):
        make_agent(f"{path}:Missing")
    with pytest.raises(ValueError, match="does not exist"):
        make_agent(f"{tmp_path / 'none.py'}:Straight")


def test_objects_that_are_not_agents_are_refused(tmp_path):
    path = tmp_path / "bad.py"
    path.write_text("class NotAnAgent:\n    pass\n")
    with pytest.raises(ValueError, match="lacks"):
        make_agent(f"{path}:NotAnAgent")


def test_trajectory_shape_is_checked():
    with pytest.raises(ValueError, match=r"\(8, 3\)"):
        Trajectory(np.zeros((4, 3)))


def test_pdm_closed_agent_drives_well_on_mini():
    suite = load_suite("mini")
    agent = make_agent("pdm_closed")
    scores = []
    for scene_id in suite.scene_ids[::4]:
        scene = suite.load(scene_id)
        truth = Privileged(
            scene,
            scene.current_index,
            scene.current_ego_state,
            scene.tracks.window(scene.current_index, 50),
            scene.ego.states,
        )
        obs = Observation(
            None,
            None,
            EgoStatus(np.zeros(2), np.zeros(2), 1),
            np.zeros((1, 3)),
            scene.instruction,
            0.0,
            scene.id,
            truth,
        )
        scores.append(score_frame(scene, agent.act(obs).poses).epdms)
    assert np.mean(scores) > 0.85
    assert "pdm_closed" in AGENTS.names()


def test_pdm_closed_needs_privileged_state():
    obs = Observation(None, None, EgoStatus(np.zeros(2), np.zeros(2), 1), np.zeros((1, 3)), "Go straight.", 0.0, "x")
    with pytest.raises(ValueError, match="privileged"):
        make_agent("pdm_closed").act(obs)
