"""Rollouts: typed results, both modes, the human agent beating constant velocity on mini."""

from __future__ import annotations

import numpy as np
import pytest

from agents import BaseAgent, Trajectory, make_agent
from metis_eval.rollout import RolloutOptions, rollout, run_scenes
from scenarios.suites import load_suite


@pytest.fixture(scope="module")
def mini():
    suite = load_suite("mini")
    return [suite.load(i) for i in suite.scene_ids]


@pytest.fixture(scope="module")
def mean_scores(mini):
    scores = {}
    for mode in ("pseudo", "closed-loop"):
        options = RolloutOptions(mode=mode, step_scores=False)
        for name in ("human", "constant_velocity"):
            results = run_scenes(make_agent(name), mini, options)
            assert all(r.scored for r in results), [r.error for r in results if not r.scored]
            scores[(name, mode)] = float(np.mean([r.epdms for r in results]))
    return scores


@pytest.mark.parametrize("mode", ["pseudo", "closed-loop"])
def test_human_beats_constant_velocity_on_mini(mean_scores, mode):
    human, cv = mean_scores[("human", mode)], mean_scores[("constant_velocity", mode)]
    assert human > cv + 0.2, (human, cv)


class Raises(BaseAgent):
    name = "raises"

    def act(self, observation):
        raise RuntimeError("boom")


class NanPlan(BaseAgent):
    name = "nan"

    def act(self, observation):
        return Trajectory(np.full((8, 3), np.nan))


@pytest.mark.parametrize("mode", ["pseudo", "closed-loop"])
def test_failing_agents_get_a_typed_outcome_and_zero(mini, mode):
    options = RolloutOptions(mode=mode, step_scores=False)
    for agent, needle in ((Raises(), "boom"), (NanPlan(), "finite")):
        result = rollout(agent, mini[0], options)
        assert result.outcome == "agent_error" and needle in result.error
        assert result.epdms == 0.0 and result.pdms == 0.0


def test_closed_loop_result_structure(mini):
    result = rollout(make_agent("human"), mini[0], RolloutOptions(step_scores=True))
    assert result.scored and [s.stage for s in result.stages] == [1, 2]
    assert result.epdms == pytest.approx(result.stages[0].epdms * result.stages[1].epdms)
    assert set(result.subscores) >= {"nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec"}


def test_batched_lockstep_equals_one_by_one(mini):
    agent = make_agent("constant_velocity")
    alone = [rollout(agent, scene, RolloutOptions(step_scores=False)).epdms for scene in mini[:4]]
    batched = [r.epdms for r in run_scenes(agent, mini[:4], RolloutOptions(step_scores=False, batch_size=4))]
    assert alone == batched
