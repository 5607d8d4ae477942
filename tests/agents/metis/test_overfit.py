"""METIS_MODEL.md 7.11: the tiny model overfits one fixed batch (L_action drops 10x in a few hundred steps)."""

import torch

from agents.metis.config import preset
from agents.metis.flow import interpolate, joint_loss
from agents.metis.model import MetisModel


def test_tiny_model_overfits_one_fixed_batch():
    torch.manual_seed(0)
    config = preset("tiny", depth=2)
    model = MetisModel(config)
    g = torch.Generator().manual_seed(1)
    h, w = config.latent_size
    latents = torch.randn(4, config.latent_channels, config.latent_frames, h, w, generator=g)
    actions = torch.randn(4, 8, 3, generator=g)
    ctx = torch.randn(4, config.text_len + 1, config.text_dim, generator=g)
    noise_v, noise_a = torch.randn(latents.shape, generator=g), torch.randn(actions.shape, generator=g)
    s_v, s_a = torch.rand(4, generator=g), torch.rand(4, generator=g)
    noisy = interpolate(latents, noise_v, s_v)
    noisy[:, :, 0] = latents[:, :, 0]
    noisy_actions = interpolate(actions, noise_a, s_a)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.0)
    first = last = None
    for _ in range(50):  # a batch of 4: the action loss falls about 200-fold by then (measured; 27-fold at 40)
        video_out, action_out = model(noisy, s_v, noisy_actions, s_a, ctx)
        losses = joint_loss(video_out, action_out, latents, noise_v, actions, noise_a, config)
        optimizer.zero_grad()
        losses.total.backward()
        optimizer.step()
        first = first if first is not None else losses.action.item()
        last = losses.action.item()
    assert last < first / 10, (first, last)
