import dataclasses

import torch

from agents.metis.config import preset
from agents.metis.model import MetisModel


def randomised(mask: str = "asymmetric", seed: int = 0, **overrides) -> MetisModel:
    """A tiny float64 model with *every* parameter re-drawn: Wan's zero-initialised heads and
    the near-zero gates would otherwise hide the very dependencies the tests look for."""
    torch.manual_seed(seed)
    model = MetisModel(dataclasses.replace(preset("tiny"), mask=mask, **overrides)).double()
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0.0, 0.05)
    return model.eval()


@dataclasses.dataclass
class Inputs:
    latents: torch.Tensor
    s_v: torch.Tensor
    actions: torch.Tensor
    s_a: torch.Tensor
    ctx: torch.Tensor


def inputs(model: MetisModel, batch: int = 2, seed: int = 1) -> Inputs:
    cfg = model.config
    g = torch.Generator().manual_seed(seed)
    h, w = cfg.latent_size
    return Inputs(
        torch.randn(batch, cfg.latent_channels, cfg.latent_frames, h, w, generator=g, dtype=torch.float64),
        torch.rand(batch, generator=g, dtype=torch.float64),
        torch.randn(batch, cfg.num_waypoints, 3, generator=g, dtype=torch.float64),
        torch.rand(batch, generator=g, dtype=torch.float64),
        torch.randn(batch, cfg.text_len + 1, cfg.text_dim, generator=g, dtype=torch.float64),
    )
