"""The Metis training-data builder and the training loop (overfitting, exact resume)."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import shapely
import torch

from agents.metis.checkpoint import load_checkpoint
from agents.metis.config import preset
from agents.metis.normalization import resize_frames, turning_acceleration
from agents.metis.train import TrainingData, TrainOptions, learning_rate, train
from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from metis_eval.training.data import (
    DataSpec,
    _recovery,
    build_training_data,
    load_training_data,
    save_training_data,
    scene_samples,
    start_steps,
)
from scenarios.geometry import to_local
from scenarios.suites import load_suite

pytestmark = pytest.mark.slow  # started first (tests/conftest.py)

SPEC = DataSpec(start_stride=20)


@pytest.fixture(scope="module")
def mini():
    return load_suite("mini")


@pytest.fixture(scope="module")
def samples(mini):
    return build_training_data(mini, SPEC, num_scenes=2)


def test_logged_samples_are_the_expert_future_and_the_env_camera(mini):
    scenario = mini.load(mini.scene_ids[0])
    out = scene_samples(scenario, SPEC, 0)
    steps = list(start_steps(scenario, SPEC.start_stride))
    assert out["frames"].shape == (2 * len(steps), 9, 64, 64, 3)
    log = scenario.ego.states
    first = steps[0]
    expected = to_local(log[first + 5 : first + 41 : 5, :3], log[first, :3])
    assert np.array_equal(out["poses"][0], expected)
    assert np.array_equal(out["velocity"][0], log[first, [3, 4]])
    # the current frame is exactly what the agent sees in the environment at the same state
    state = core.reset(scenario, EnvConfig(), start=first)
    obs = core.observe(state, core.Sensors(scenario, EnvConfig()))
    assert np.array_equal(out["frames"][0, 0], resize_frames(obs.camera[None], 64, 64)[0])
    # the ego status is what the agent reads there: the lateral acceleration from the pose
    # history, not the state's (a simulated state's is always 0, a logged one's is not)
    read = [obs.ego_status.acceleration[0], turning_acceleration(obs.ego_status.velocity, obs.history)]
    assert np.allclose(out["acceleration"][0], read, rtol=0, atol=1e-12)
    yaw_rate = (log[first, 2] - log[first - 5, 2]) / 0.5
    assert out["acceleration"][0][1] == pytest.approx(log[first, 3] * yaw_rate, abs=1e-9)


def test_recovery_samples_start_off_the_log_and_rejoin_it(mini):
    scenario = mini.load(mini.scene_ids[0])
    out = scene_samples(scenario, SPEC, 0)
    log = scenario.ego.states
    first = next(iter(start_steps(scenario, SPEC.start_stride)))
    start, drive = _recovery(log, first, np.random.default_rng([SPEC.seed, 0, first, 0]), SPEC)
    assert np.hypot(*(start[:2] - log[first, :2])) > 0.05  # off the log
    assert np.array_equal(out["poses"][1], to_local(drive[5::5, :3], start[:3]))
    assert np.array_equal(out["velocity"][1], start[[3, 4]])
    # the tracked recovery drive ends back on the logged path (it may lag or lead along it)
    # (NAVSIM's LQR first runs wide on the heading error, then comes back with a small overshoot)
    path = shapely.LineString(log[first : first + 80, :2])
    deviation = [path.distance(shapely.Point(p)) for p in drive[:, :2]]
    assert deviation[0] > 0.05 and deviation[-1] < 0.6 and deviation[-1] < max(deviation) / 2


def test_build_is_deterministic_and_independent_of_workers(mini, samples):
    again = build_training_data(mini, SPEC, num_scenes=2, workers=2)
    for field in dataclasses.fields(TrainingData):
        assert np.array_equal(getattr(samples, field.name), getattr(again, field.name)), field.name


def test_save_and_load_without_pickles(samples, tmp_path):
    save_training_data(samples, tmp_path / "data")
    loaded = load_training_data(tmp_path / "data")
    assert np.array_equal(loaded.frames, samples.frames)
    assert list(loaded.scene_ids) == list(samples.scene_ids)


def test_training_data_validation_names_the_field(samples):
    samples.validate(preset("tiny"))
    bad = dataclasses.replace(samples, poses=samples.poses[:, :4])
    with pytest.raises(ValueError, match="poses: expected shape"):
        bad.validate(preset("tiny"))


def test_learning_rate_schedule():
    rates = [learning_rate(k, 100, 1e-3, 10, 0.1) for k in range(100)]
    assert rates[0] == pytest.approx(1e-4) and max(rates) == pytest.approx(1e-3)
    assert rates[-1] == pytest.approx(1e-4, rel=0.05)
    assert all(a >= b for a, b in itertools.pairwise(rates[10:]))


FAST = dict(depth=2)
SMALL = dict(image_height=32, image_width=32)  # a quarter of the video tokens: half the step time


@pytest.fixture(scope="module")
def small_samples(mini):
    """One scene's 8 samples: a set small enough to overfit in 200 steps (2 scenes, 16 samples: 1.3x the time)."""
    return build_training_data(mini, dataclasses.replace(SPEC, **SMALL), num_scenes=1)


def test_training_overfits_a_small_set(small_samples, tmp_path):
    samples, history = small_samples, []
    options = TrainOptions(steps=200, batch_size=len(samples), lr=2e-3, warmup_steps=10, codec_steps=20, save_every=0)
    config = preset("tiny", **FAST, **SMALL)
    policy = train(samples, config, options, tmp_path / "run", on_progress=lambda *a: history.append(a))
    action = [m["action"] for phase, _, _, m in history if phase == "model"]
    assert len(action) == 200
    # fresh noise and timesteps every step, so the loss cannot reach 0 this quickly; 4.9x measured
    # (4.6x on 2 scenes' 16 samples; at 64 px 3.6x, in twice the time)
    assert np.mean(action[-20:]) < np.mean(action[:20]) / 3, (np.mean(action[:20]), np.mean(action[-20:]))
    assert policy.metadata["steps"] == 200 and policy.metadata["wall_time_s"] > 0
    loaded = load_checkpoint(tmp_path / "run")
    assert loaded.metadata["final_action_loss"] == policy.metadata["final_action_loss"]


class _Stop(Exception):
    pass


def test_resumed_training_ends_with_the_same_weights(samples, tmp_path):
    options = TrainOptions(steps=6, batch_size=4, codec_steps=3, save_every=3)
    config = preset("tiny", **FAST)
    straight = train(samples, config, options, tmp_path / "straight")

    def stop_at_5(phase, step, total, metrics):
        if phase == "model" and step == 5:
            raise _Stop

    with pytest.raises(_Stop):
        train(samples, config, options, tmp_path / "resumed", on_progress=stop_at_5)
    resumed = train(samples, config, options, tmp_path / "resumed", resume=True)
    assert resumed.metadata["resumed_from_step"] == 3
    a, b = straight.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (tmp_path / "straight/model.safetensors").read_bytes() == (
        tmp_path / "resumed/model.safetensors"
    ).read_bytes()


def test_the_train_command_end_to_end(tmp_path):
    from typer.testing import CliRunner

    from agents.metis.checkpoint import load_checkpoint
    from metis_eval.cli.main import app

    out = tmp_path / "ckpt"
    args = ["train", "--preset", "tiny", "--suite", "mini", "--num-scenes", "2", "--steps", "2", "--codec-steps", "1"]
    args += ["--batch-size", "4", "--save-every", "0", "--out", str(out), "--cache-dir", str(tmp_path / "cache")]
    args += ["--recovery-lateral", "0.8", "--recovery-heading", "0.2"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "saved" in result.output and "samples from 2 scenes" in result.output
    policy = load_checkpoint(out)
    assert policy.metadata["steps"] == 2 and policy.metadata["suite"] == "mini"
    spec = policy.metadata["data_spec"]  # the recovery bounds reach the data builder (and its cache key)
    assert (spec["lateral_m"], spec["heading_rad"], spec["perturbed"]) == ("0.8", "0.2", "1"), spec
    command = policy.metadata["command"]
    assert command.startswith("metis-eval train --preset tiny --suite mini") and "--steps 2" in command, command


def test_a_mixture_trains_on_each_suites_first_scenes_and_names_them(tmp_path):
    from typer.testing import CliRunner

    from metis_eval.cli.main import app
    from metis_eval.training.data import load_or_build

    out, cache = tmp_path / "ckpt", tmp_path / "cache"
    args = ["train", "--suite", "mini:2", "--suite", "town-mini:1", "--steps", "1", "--codec-steps", "1"]
    args += ["--batch-size", "2", "--save-every", "0", "--out", str(out), "--cache-dir", str(cache)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    meta = load_checkpoint(out).metadata
    assert meta["suite"] == "mini:2+town-mini:1" and meta["num_scenes"] == 3, meta
    assert [(s["suite"], s["num_scenes"]) for s in meta["sources"]] == [("mini", 2), ("town-mini", 1)]
    # each source is the one-suite build of the same scenes, cached under the one-suite key
    spec = DataSpec(seed=0)
    alone, key = load_or_build(load_suite("mini"), spec, cache, num_scenes=2)
    assert meta["sources"][0]["data_key"] == key and meta["sources"][0]["num_samples"] == len(alone)
    assert meta["num_samples"] == sum(s["num_samples"] for s in meta["sources"])
    assert "--suite mini:2 --suite town-mini:1" in meta["command"], meta["command"]
    assert meta["lateral_acceleration"] == "yaw_rate"  # what the agent's `auto` reads


@pytest.mark.parametrize(
    ("suites", "expected"),
    [
        (["mini:0"], "N a positive number of scenes, found '0'"),
        (["mini:x"], "found 'x'"),
        ([":3"], "found no suite name"),
        (["mini", "mini:2"], "a suite is given twice"),
        (["mini", "citywalk-mini"], "all driving or all walking suites"),
    ],
)
def test_a_bad_mixture_is_refused_naming_the_flag(suites, expected, tmp_path):
    from typer.testing import CliRunner

    from metis_eval.cli.main import app

    args = ["train", *[a for s in suites for a in ("--suite", s)], "--steps", "1", "--out", str(tmp_path / "c")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code != 0 and "--suite" in result.output and expected in result.output, result.output
    assert not (tmp_path / "c").exists()
