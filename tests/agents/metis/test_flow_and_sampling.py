"""Flow matching, the schedule, the causal codec and the samplers (METIS_MODEL.md 7.8-7.10)."""

import dataclasses

import numpy as np
import pytest
import torch

from agents.metis.codec import CausalCodec
from agents.metis.config import preset
from agents.metis.flow import interpolate, joint_loss, schedule, shift_sigma, velocity
from agents.metis.sampling import medoid, oracle_ade, sample_actions, sample_with_video
from tests.agents.metis.helpers import inputs, randomised


@pytest.mark.parametrize("steps", [1, 2, 5, 10])
@pytest.mark.parametrize("shift", [1.0, 5.0])
def test_schedule_runs_from_noise_to_data(steps, shift):
    s = schedule(steps, shift)
    assert s[0] == 0.0 and s[-1] == 1.0
    assert torch.all(s[1:] > s[:-1])
    assert abs(float((s[1:] - s[:-1]).sum()) - 1.0) < 1e-15


def test_schedule_rejects_zero_steps():
    with pytest.raises(ValueError, match="at least 1"):
        schedule(0, 1.0)


def test_shift_map():
    u = torch.linspace(0, 1, 11, dtype=torch.float64)
    assert torch.equal(shift_sigma(u, 1.0), u)
    shifted = shift_sigma(u, 5.0)
    assert shifted[0] == 0 and shifted[-1] == 1 and torch.all(shifted[1:-1] > u[1:-1])


def test_wan_sign_round_trip():
    """A Wan-convention step (x + out * d_sigma, sigma = 1 - s) equals a Metis step (x + v * d_s)."""
    g = torch.Generator().manual_seed(0)
    x, out = (
        torch.randn(4, 8, 3, generator=g, dtype=torch.float64),
        torch.randn(4, 8, 3, generator=g, dtype=torch.float64),
    )
    s0, s1 = 0.3, 0.55
    metis = x + (s1 - s0) * velocity(out, wan_sign=True)
    wan = x + out * ((1 - s1) - (1 - s0))
    assert torch.allclose(metis, wan, atol=1e-15, rtol=0)
    assert torch.equal(velocity(out, wan_sign=False), out)


def test_euler_with_the_true_velocity_recovers_the_data_exactly():
    g = torch.Generator().manual_seed(1)
    data, noise = (
        torch.randn(3, 8, 3, generator=g, dtype=torch.float64),
        torch.randn(3, 8, 3, generator=g, dtype=torch.float64),
    )
    s = schedule(7, 5.0)
    x = interpolate(data, noise, torch.zeros(3, dtype=torch.float64))
    for k in range(7):
        x = x + float(s[k + 1] - s[k]) * (data - noise)
    assert torch.allclose(x, data, atol=1e-12)


def test_video_loss_ignores_the_current_frame_prediction():
    cfg = preset("tiny")
    g = torch.Generator().manual_seed(2)
    h, w = cfg.latent_size
    shape = (2, cfg.latent_channels, cfg.latent_frames, h, w)
    video_out = torch.randn(shape, generator=g, dtype=torch.float64, requires_grad=True)
    action_out = torch.randn(2, 8, 3, generator=g, dtype=torch.float64, requires_grad=True)
    latents, noise_v = (
        torch.randn(shape, generator=g, dtype=torch.float64),
        torch.randn(shape, generator=g, dtype=torch.float64),
    )
    actions, noise_a = (
        torch.randn(2, 8, 3, generator=g, dtype=torch.float64),
        torch.randn(2, 8, 3, generator=g, dtype=torch.float64),
    )
    losses = joint_loss(video_out, action_out, latents, noise_v, actions, noise_a, cfg)
    (grad,) = torch.autograd.grad(losses.video, video_out)
    assert grad[:, :, 0].abs().max() == 0
    assert grad[:, :, 1:].abs().min() > 0
    assert torch.allclose(losses.total, losses.action + cfg.video_loss_weight * losses.video)


def test_codec_is_causal_in_time():
    torch.manual_seed(0)
    codec = CausalCodec(preset("tiny")).double().eval()
    g = torch.Generator().manual_seed(3)
    clip = torch.rand(2, 9, 3, 64, 64, generator=g, dtype=torch.float64) * 2 - 1
    changed = clip.clone()
    changed[:, 1:] = torch.rand(2, 8, 3, 64, 64, generator=g, dtype=torch.float64)
    with torch.no_grad():
        z1, z2 = codec.encode(clip), codec.encode(changed)
        alone = codec.encode_current(clip[:, 0])
        assert z1.shape == (2, 16, 3, 8, 8)
        assert torch.equal(z1[:, :, :1], z2[:, :, :1])
        assert (z1[:, :, 1:] - z2[:, :, 1:]).abs().max() > 1e-6
        assert torch.equal(alone, z1[:, :, :1])
        assert codec.decode(z1).shape == clip.shape


def _current_and_noise(model, batch=2, samples=3, seed=5):
    x = inputs(model, batch)
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(batch * samples, 8, 3, generator=g, dtype=torch.float64)
    h, w = model.config.latent_size
    video_noise = torch.randn(batch * samples, model.config.latent_channels, 2, h, w, generator=g, dtype=torch.float64)
    return x, noise, video_noise


@pytest.mark.parametrize("steps", [1, 2, 5, 10])
def test_cached_sampling_equals_uncached(steps):
    model = randomised()
    x, noise, _ = _current_and_noise(model)
    cached = sample_actions(model, x.latents[:, :, :1], x.ctx, noise, steps, cache=True)
    fresh = sample_actions(model, x.latents[:, :, :1], x.ctx, noise, steps, cache=False)
    assert torch.equal(cached, fresh)


def test_with_video_actions_equal_action_only_under_asymmetric():
    """Fast-WAM's infer_joint vs infer_action check, as a test: future video never reaches the actions."""
    model = randomised("asymmetric")
    x, noise, video_noise = _current_and_noise(model)
    action_only = sample_actions(model, x.latents[:, :, :1], x.ctx, noise, 4)
    with_video, future = sample_with_video(model, x.latents[:, :, :1], x.ctx, noise, video_noise, 4)
    assert torch.equal(action_only, with_video)
    assert future.shape == video_noise.shape and (future - video_noise).abs().max() > 1e-6


def test_joint_model_refuses_action_only_inference():
    model = randomised("joint")
    x, noise, video_noise = _current_and_noise(model)
    with pytest.raises(ValueError, match="with_video=True"):
        sample_actions(model, x.latents[:, :, :1], x.ctx, noise, 2)
    actions, _ = sample_with_video(model, x.latents[:, :, :1], x.ctx, noise, video_noise, 2)
    assert torch.isfinite(actions).all()


def test_best_of_n_rules():
    candidates = np.zeros((5, 8, 3))
    candidates[:, :, 0] = np.array([10.0, 0.0, 0.5, 0.6, 1.0])[:, None]  # one outlier; the median is 0.6
    assert medoid(candidates) == 3
    reference = np.zeros((8, 3))
    reference[:, 0] = 9.0
    assert oracle_ade(candidates, reference) == 0


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match=r"MetisConfig\.mask"):
        dataclasses.replace(preset("tiny"), mask="sparse")
    with pytest.raises(ValueError, match=r"MetisConfig\.image_height"):
        dataclasses.replace(preset("tiny"), image_height=60)
    with pytest.raises(KeyError, match="did you mean 'tiny'"):
        preset("tiyn")
