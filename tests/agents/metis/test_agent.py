"""The ``metis`` agent: registry, observations in, plans out, best-of-N labelling, the shipped checkpoint."""

import numpy as np
import pytest
import torch

from agents import make_agent
from agents.metis.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint, save_checkpoint
from agents.metis.config import preset
from agents.metis.policy import MetisPolicy
from agents.types import EgoStatus, Observation, Trajectory


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    policy = MetisPolicy.create(preset("tiny"), seed=0)
    with torch.no_grad():
        for p in policy.model.parameters():
            p.normal_(0, 0.05)
    return save_checkpoint(policy, tmp_path_factory.mktemp("ckpt") / "random")


def _observation(i: int, camera=True) -> Observation:
    rng = np.random.default_rng(i)
    return Observation(
        camera=rng.integers(0, 256, (128, 128, 3), dtype=np.uint8) if camera else None,
        bev=None,
        ego_status=EgoStatus(np.array([8.0 + i, 0.0]), np.array([0.1, 0.0]), command=i % 4),
        history=np.zeros((4, 3)),
        instruction="Go straight.",
        time_s=0.5 * i,
        scene_id=f"scene-{i}",
    )


def test_the_registry_builds_metis(checkpoint):
    agent = make_agent("metis", checkpoint=str(checkpoint), steps=2)
    plan = agent.act(_observation(0))
    assert isinstance(plan, Trajectory) and plan.poses.shape == (8, 3) and np.isfinite(plan.poses).all()
    assert plan.info["inference"] == "action-only" and plan.info["oracle"] is False
    assert agent.sensors == frozenset({"camera"})


def test_act_batch_matches_act_and_is_seeded_per_observation(checkpoint):
    agent = make_agent("metis", checkpoint=str(checkpoint), steps=2)
    observations = [_observation(i) for i in range(3)]
    batched = agent.act_batch(observations)
    single = [agent.act(o) for o in observations]
    for a, b in zip(batched, single, strict=True):
        np.testing.assert_allclose(a.poses, b.poses, atol=1e-5)
    again = agent.act_batch(list(reversed(observations)))[::-1]
    for a, b in zip(batched, again, strict=True):
        np.testing.assert_allclose(a.poses, b.poses, atol=1e-5)
    other_seed = make_agent("metis", checkpoint=str(checkpoint), steps=2, seed=1).act(observations[0])
    assert np.abs(other_seed.poses - single[0].poses).max() > 1e-4


def test_best_of_n_is_labelled(checkpoint):
    medoid = make_agent("metis", checkpoint=str(checkpoint), steps=2, num_samples=4)
    plan = medoid.act(_observation(1))
    assert plan.info["selection"] == "medoid" and plan.info["oracle"] is False and medoid.name == "metis"
    oracle = make_agent("metis", checkpoint=str(checkpoint), steps=2, num_samples=4, selection="oracle_ade")
    assert "oracle" in oracle.name and "privileged" in oracle.sensors
    with pytest.raises(ValueError, match="privileged"):
        oracle.act(_observation(1))  # an oracle needs the logged expert


def test_with_video_inference_runs_and_agrees_with_action_only(checkpoint):
    plain = make_agent("metis", checkpoint=str(checkpoint), steps=3).act(_observation(2))
    video = make_agent("metis", checkpoint=str(checkpoint), steps=3, with_video=True).act(_observation(2))
    assert video.info["inference"] == "with-video"
    np.testing.assert_allclose(plain.poses, video.poses, atol=1e-5)


def test_bad_options_and_inputs_are_reported(checkpoint, tmp_path):
    with pytest.raises(ValueError, match="selection"):
        make_agent("metis", checkpoint=str(checkpoint), selection="best")
    with pytest.raises(ValueError, match="at least 1"):
        make_agent("metis", checkpoint=str(checkpoint), steps=0)
    with pytest.raises(ValueError, match="front camera"):
        make_agent("metis", checkpoint=str(checkpoint)).act(_observation(0, camera=False))
    joint = save_checkpoint(MetisPolicy.create(preset("tiny", mask="joint")), tmp_path / "joint")
    with pytest.raises(ValueError, match="with_video=True"):
        make_agent("metis", checkpoint=str(joint))
    assert make_agent("metis", checkpoint=str(joint), with_video=True, steps=1).act(_observation(0)).poses.shape == (
        8,
        3,
    )


def test_the_shipped_checkpoint_loads():
    policy = load_checkpoint(DEFAULT_CHECKPOINT)
    assert policy.config.preset == "tiny" and policy.config.mask == "asymmetric"
    assert (DEFAULT_CHECKPOINT / "model.safetensors").stat().st_size <= 25 * 2**20
    training = policy.metadata
    assert (
        training["suite"] == "navtrain:600+town-train:200"
        and training["lateral_acceleration"] == "yaw_rate"
        and training["steps"] >= 1000
        and training["command"].startswith("metis-eval train")
    )


def test_the_model_reads_the_lateral_acceleration_from_the_pose_history_unless_told_the_state(checkpoint):
    # a simulated ego in mid-turn: its state says a_y = 0 (as NAVSIM's simulator leaves it), while
    # its history turned 0.1 rad in the last 0.5 s at 8 m/s: 8 x 0.2 rad/s = 1.6 m/s^2
    history = np.array([[-12.0, 0.9, -0.3], [-8.0, 0.4, -0.2], [-4.0, 0.1, -0.1], [0.0, 0.0, 0.0]])
    turning = Observation(
        camera=_observation(0).camera,
        bev=None,
        ego_status=EgoStatus(np.array([8.0, 0.0]), np.array([0.3, 0.0]), command=0),
        history=history,
        instruction="Turn left.",
        time_s=0.0,
        scene_id="scene-turn",
    )
    from_history = make_agent("metis", checkpoint=str(checkpoint), steps=2, lateral_acceleration="history")
    from_state = make_agent("metis", checkpoint=str(checkpoint), steps=2, lateral_acceleration="state")
    np.testing.assert_allclose(from_history._acceleration(turning), [0.3, 1.6], atol=1e-12)
    np.testing.assert_allclose(from_state._acceleration(turning), [0.3, 0.0], atol=0)
    assert np.abs(from_history.act(turning).poses - from_state.act(turning).poses).max() > 1e-4
    with pytest.raises(ValueError, match="lateral_acceleration: expected one of"):
        make_agent("metis", checkpoint=str(checkpoint), lateral_acceleration="log")


def test_auto_reads_the_lateral_acceleration_the_checkpoint_was_trained_on(checkpoint, tmp_path):
    assert make_agent("metis", checkpoint=str(checkpoint)).lateral_acceleration == "state"  # no such metadata
    policy = load_checkpoint(checkpoint)
    yaw_rate = save_checkpoint(policy, tmp_path / "yaw", metadata={"lateral_acceleration": "yaw_rate"})
    assert make_agent("metis", checkpoint=str(yaw_rate)).lateral_acceleration == "history"
    assert make_agent("metis", checkpoint=str(yaw_rate), lateral_acceleration="state").lateral_acceleration == "state"
    # the shipped checkpoint was trained on speed x yaw rate; the previous ones on logged values,
    # and their plans are what they were
    assert make_agent("metis").lateral_acceleration == "history"
    for previous in ("v1", "v2"):
        assert make_agent("metis", checkpoint=str(DEFAULT_CHECKPOINT.parent / previous)).lateral_acceleration == "state"
