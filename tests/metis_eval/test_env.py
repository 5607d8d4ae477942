"""The gymnasium environment: registration, check_env, determinism, lifecycle errors, traffic."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import metis_eval  # noqa: F401 - registers the environment
from metis_eval.env import EpisodeFinishedError, NotResetError, StaleStateError, core
from metis_eval.env.config import EnvConfig
from metis_eval.env.gym_env import LogReplayEnv
from scenarios.suites import load_suite
from scenarios.testing import world_w_scenario


def cv_plan(obs) -> np.ndarray:
    v = float(obs["ego_status"][0])
    return np.array([[0.5 * k * v, 0.0, 0.0] for k in range(1, 9)], dtype=np.float32)


@pytest.mark.parametrize("mode", ["closed-loop", "pseudo"])
def test_check_env_passes(mode):
    env = LogReplayEnv(suite="mini", mode=mode, reward="none", scenario="mini-00003-cut_in")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium warns about unbounded Box spaces, which are intended
        check_env(env, skip_render_check=True)


def test_gymnasium_make_and_a_full_episode():
    env = gym.make("metis_eval/LogReplay-v0", suite="mini")
    obs, info = env.reset(seed=0, options={"scenario": "mini-00000-following"})
    assert obs["camera"].shape == (128, 128, 3) and obs["camera"].dtype == np.uint8
    assert env.observation_space.contains(obs)
    steps, done = 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(cv_plan(obs))
        steps += 1
        done = terminated or truncated
        assert 0.0 <= reward <= 1.0 and set(info["subscores"]) >= {"nc", "dac", "ep"}
        assert set(info["events"]) >= {"collision", "offroad", "red_light"}
    assert steps == 8 and truncated and info["step"] == 40


def test_stepping_before_reset_and_after_the_end_raises():
    env = LogReplayEnv(suite="mini", reward="none", camera=None)
    with pytest.raises(NotResetError):
        env.step(np.zeros((8, 3), dtype=np.float32))
    obs, _ = env.reset(options={"scenario": "mini-00000-following", "mode": "pseudo"})
    _, _, terminated, truncated, _ = env.step(cv_plan(obs))
    assert terminated and not truncated  # pseudo mode: one decision
    with pytest.raises(EpisodeFinishedError):
        env.step(cv_plan(obs))


def test_unknown_reset_option_is_refused():
    env = LogReplayEnv(suite="mini", reward="none", camera=None)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"scenaro": "mini-00000-following"})


def _episode(seed: int, traffic: str):
    env = LogReplayEnv(suite="mini", traffic=traffic, scenario="mini-00008-crossing")
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(cv_plan(obs))
        out.append((obs, reward, info))
        done = terminated or truncated
    return out, env.unwrapped.state if hasattr(env, "unwrapped") else env.state


@pytest.mark.parametrize("traffic", ["log", "reactive"])
def test_same_seed_and_options_give_identical_episodes(traffic):
    a, state_a = _episode(3, traffic)
    b, state_b = _episode(3, traffic)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x[0]["camera"], y[0]["camera"])
        np.testing.assert_array_equal(x[0]["ego_status"], y[0]["ego_status"])
        assert x[1:] == y[1:] if len(x) == 2 else (x[1] == y[1] and x[2] == y[2])
    np.testing.assert_array_equal(state_a.ego, state_b.ego)
    assert core.score(state_a).epdms == core.score(state_b).epdms


def test_a_state_steps_once_with_reactive_traffic():
    scene = load_suite("mini").load("mini-00000-following")
    state = core.reset(scene, EnvConfig(traffic="reactive", camera=None, reward="none"))
    plan = np.array([[5.0 * k, 0.0, 0.0] for k in range(1, 9)])
    core.step(state, plan)
    with pytest.raises(StaleStateError):
        core.step(state, plan)


def _stopped_ego_run(traffic: str) -> float:
    """A car approaches a stopped ego from behind (40 m back at t = 0); the smallest gap to its rear."""
    scene = world_w_scenario(speed=0.0, boxes=[{"x": -60.0, "y": 0.0, "vx": 10.0, "length": 4.0, "width": 2.0}])
    state = core.reset(scene, EnvConfig(traffic=traffic, camera=None, reward="none"))
    stay = np.zeros((8, 3))
    gaps = []
    while not state.done:
        state, _ = core.step(state, stay)
        snap = state.agents[-1]
        gaps.append(state.ego_state[0] - 1.127 - (snap.x[0, 0] + 2.0))
    return min(gaps)


def test_reactive_traffic_brakes_for_a_stopped_ego_where_the_log_drives_through():
    assert _stopped_ego_run("log") < 0.0  # the logged car drives into (through) the ego
    assert _stopped_ego_run("reactive") > 0.5  # the IDM driver stops behind it


def test_pseudo_stage_two_starts_at_a_variant():
    env = LogReplayEnv(suite="mini", mode="pseudo", reward="none", camera=None, privileged=True)
    _, info = env.reset(options={"scenario": "mini-00003-cut_in", "stage": 2, "variant": 1})
    assert info["synthetic"] and info["stage"] == 2
    assert info["privileged"].expert_log.shape[0] > info["privileged"].step
