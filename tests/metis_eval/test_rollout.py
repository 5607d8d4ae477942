"""Rollouts: typed results, both modes, the human agent beating constant velocity on mini."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents import BaseAgent, Trajectory, make_agent
from metis_eval.rollout import RolloutOptions, rollout, run_scenes
from scenarios.suites import load_suite
from tests import golden


@pytest.fixture(scope="module")
def mini():
    suite = load_suite("mini")
    return [suite.load(i) for i in suite.scene_ids]


@pytest.fixture(scope="module")
def mean_scores():
    """Mean EPDMS of the human and constant velocity on mini, from the golden table.

    ``tests/metis_eval/test_golden_*.py`` recompute every row of that table from the live code
    and fail on a difference of 1e-9, so these are the numbers a rollout gives today, without
    rolling the same 24 scenes out a second time in each mode.
    """
    table = json.loads(golden.PATH.read_text())
    scores = {}
    for mode in ("pseudo", "closed-loop"):
        for name in ("human", "constant_velocity"):
            rows = table[f"{name}/{mode}"]
            assert len(rows) == len(load_suite("mini").scene_ids)
            assert all(r["outcome"] == "scored" for r in rows.values()), rows
            scores[(name, mode)] = float(np.mean([r["epdms"] for r in rows.values()]))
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


class Recorder(BaseAgent):
    """Constant velocity that keeps every observation (it drifts off the log, as a driven ego does)."""

    name = "recorder"

    def __init__(self):
        self.inner, self.seen = make_agent("constant_velocity"), []

    def act(self, observation):
        self.seen.append(observation)
        return self.inner.act(observation)


def test_stage_two_history_is_the_driven_past_not_the_log(mini):
    agent = Recorder()
    rollout(agent, mini[3], RolloutOptions(mode="closed-loop", step_scores=False))
    by_time = {round(o.time_s, 3): o for o in agent.seen}
    before, first = by_time[3.5], by_time[4.0]  # the last round of stage 1, the first of stage 2
    # the pose at 3.0 s seen from 3.5 s, carried into the 4.0 s frame by the 3.5 s pose, is what
    # the 4.0 s observation holds for 3.0 s: only true if both histories are the same (driven) past
    from scenarios.geometry import to_world

    np.testing.assert_allclose(to_world(before.history[-2], first.history[-2]), first.history[-3], atol=1e-9)


class Spy(BaseAgent):
    """Forwards to an agent and keeps the info of every plan it returns."""

    name = "spy"

    def __init__(self, inner):
        self.inner, self.sensors, self.infos = inner, inner.sensors, []

    def reset(self, info):
        self.inner.reset(info)

    def act_batch(self, observations):
        plans = self.inner.act_batch(observations)
        self.infos += [(o.time_s, p.info) for o, p in zip(observations, plans, strict=True)]
        return plans


def test_metis_blends_consecutive_plans_only_in_closed_loop(mini):
    # Three samples (not the default twelve): blending is per round, whatever the sample count.
    spy = Spy(make_agent("metis", steps=2, num_samples=3, consistency=0.5))
    closed = rollout(spy, mini[0], RolloutOptions(mode="closed-loop", step_scores=False))
    assert closed.scored
    blended = [round(t, 3) for t, info in spy.infos if info["blended"]]
    assert blended == [0.5 * k for k in range(1, 16)]  # every round after the first, across the stages
    spy.infos.clear()
    pseudo = rollout(spy, mini[0], RolloutOptions(mode="pseudo", step_scores=False))
    assert spy.infos and not any(info["blended"] for _, info in spy.infos)
    plain = make_agent("metis", steps=2, num_samples=3, consistency=0.0)
    plain = rollout(plain, mini[0], RolloutOptions(mode="pseudo", step_scores=False))
    assert pseudo.epdms == plain.epdms  # pseudo frames are planned independently, as NAVSIM plans them
