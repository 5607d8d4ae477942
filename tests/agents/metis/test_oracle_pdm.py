"""The shipped Metis checkpoint with ``oracle_pdm``: labelled, privileged, the argmax of the EPDMS against the log."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents import make_agent
from agents.metis.sampling import ORACLE_SELECTIONS, SELECTIONS
from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from metrics.oracle import candidate_epdms, is_logged_state
from scenarios.suites import load_suite

PSEUDO = EnvConfig(mode="pseudo", reward="none")


@pytest.fixture(scope="module")
def agent():
    return make_agent("metis", steps=1, num_samples=3, selection="oracle_pdm")


def _observation(scene, config=PSEUDO, *, privileged=True, stage=1, expert_log=None):
    state = core.reset(scene, config, stage=stage, expert_log=expert_log)
    return core.observe(state, core.Sensors(scene, config), privileged=privileged)


@pytest.fixture(scope="module")
def observations():
    """Privileged observations: t0 of three scenes, a synthetic stage-2 start, closed loop 0.5 s in (off the log)."""
    mini = load_suite("mini")
    cut_in, following = mini.load("mini-00003-cut_in"), mini.load("mini-00000-following")
    # a frame where the shipped checkpoint's oracle choice is not its medoid (checked below)
    lane_change = mini.load("mini-00011-lane_change")
    synthetic = cut_in.stage2_scenario(1)
    closed = dataclasses.replace(PSEUDO, mode="closed-loop")
    state = core.reset(following, closed)
    state, _ = core.step(state, following.human_future_poses)  # 5 ticks of LQR tracking: off the log
    drifted = core.observe(state, core.Sensors(following, closed), privileged=True)
    return {
        "cut_in": _observation(cut_in),
        "following": _observation(following),
        "lane_change": _observation(lane_change),
        "s2": _observation(synthetic, stage=2, expert_log=cut_in.ego.states),
        "closed": drifted,
    }


def _plan_and_candidates(agent, observation):
    """The agent's plan and the (N, 8, 3) candidates it chose among (read where ``_choose`` receives them)."""
    seen = []
    choose = agent._choose

    def spy(obs, candidates):
        seen.append(np.array(candidates, dtype=np.float64))
        return choose(obs, candidates)

    agent._choose = spy
    try:
        plan = agent.act(observation)
    finally:
        del agent._choose  # back to the class's method
    return plan, seen[0]


def test_oracle_pdm_is_a_labelled_oracle_that_asks_for_the_privileged_sensor(agent):
    assert "oracle_pdm" in SELECTIONS and "oracle_pdm" in ORACLE_SELECTIONS
    assert agent.oracle and agent.name == "metis[oracle best-of-3]"
    assert agent.sensors == frozenset({"camera", "privileged"})


@pytest.mark.parametrize("key", ["cut_in", "following", "s2", "closed"])
def test_the_chosen_sample_is_the_argmax_of_candidate_epdms(agent, observations, key):
    observation = observations[key]
    truth = observation.privileged
    plan, candidates = _plan_and_candidates(agent, observation)
    assert candidates.shape == (3, 8, 3) and np.ptp(candidates, axis=0).max() > 1e-3  # three distinct samples
    assert plan.info["oracle"] is True and plan.info["selection"] == "oracle_pdm" and plan.info["num_samples"] == 3
    scores = candidate_epdms(truth.scenario, truth.step, truth.ego_state, candidates)
    assert plan.info["sample"] == int(np.argmax(scores)), scores
    np.testing.assert_array_equal(plan.poses, candidates[plan.info["sample"]])
    # pseudo frames start on the log (the synthetic scene's own start included); closed loop has left it
    assert is_logged_state(truth.scenario, truth.step, truth.ego_state) == (key != "closed")


def test_without_the_privileged_state_the_oracle_names_the_scene(agent):
    scene = load_suite("mini").load("mini-00000-following")
    with pytest.raises(ValueError, match=r"mini-00000-following: metis selection 'oracle_pdm' .*privileged"):
        agent.act(_observation(scene, privileged=False))


def test_an_unknown_selection_is_refused_with_the_closest_rule():
    with pytest.raises(ValueError, match=r"selection: expected one of .*did you mean 'oracle_pdm'"):
        make_agent("metis", steps=1, num_samples=3, selection="oracle-pdm")
    with pytest.raises(ValueError, match=r"selection: expected one of \('medoid', 'oracle_ade', 'oracle_pdm'\)"):
        make_agent("metis", steps=1, selection="best")


def test_the_rule_is_neither_the_first_sample_nor_the_medoid(agent, observations):
    # The argmax test above would also pass for a rule that always took sample 0 whenever the
    # scores happened to favour it; across these frames the oracle's choice differs from both.
    from agents.metis.sampling import medoid

    chosen = {key: _plan_and_candidates(agent, obs) for key, obs in observations.items()}
    assert any(plan.info["sample"] != 0 for plan, _ in chosen.values())
    assert any(plan.info["sample"] != medoid(candidates) for plan, candidates in chosen.values())
