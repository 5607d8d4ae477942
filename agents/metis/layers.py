"""Building blocks of one Mixture-of-Transformers layer (METIS_MODEL.md section 2).

Parameter names follow Wan2.2 (``self_attn.{q,k,v,o,norm_q,norm_k}``, ``norm3``,
``cross_attn.*``, ``ffn.{0,2}``, ``modulation``) so Wan weights load without remapping. A block
owns an expert's projections only: the attention itself is shared between the experts and lives
in :mod:`agents.metis.model`.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class RMSNorm(nn.Module):
    """RMS normalisation with a learned scale (Wan's ``WanRMSNorm``)."""

    def __init__(self, dim: int, eps: float) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: Tensor) -> Tensor:
        """Normalise over the last dimension."""
        return x * torch.rsqrt(x.pow(2).mean(dim=-1, keepdim=True) + self.eps) * self.weight


def random_modulation(rows: int, dim: int) -> Tensor:
    """Wan's adaLN modulation init, ``randn(1, rows, dim) / sqrt(dim)``; uninitialised on the meta device.

    Meta tensors hold no values, and torch's meta kernels for ``randn`` and division are Python
    references whose first call in a process imports sympy and torch._dynamo (about 2 s), which
    checking a checkpoint's shapes on the meta device must not pay.
    """
    if torch.get_default_device().type == "meta":
        return torch.empty(1, rows, dim)
    return torch.randn(1, rows, dim) / math.sqrt(dim)


def sinusoidal_embedding(t: Tensor, dim: int) -> Tensor:
    """Wan's timestep embedding: cos then sin, base 10000, computed in float64.

    Args:
        t: (B,) network timesteps (0 = clean, 1000 = pure noise).
        dim: Embedding width (even).

    Returns:
        (B, dim) in float64; callers cast to the model dtype.
    """
    half = dim // 2
    freqs = torch.pow(10000.0, -torch.arange(half, dtype=torch.float64, device=t.device) / half)
    angles = torch.outer(t.to(torch.float64), freqs)
    return torch.cat([torch.cos(angles), torch.sin(angles)], dim=1)


def rope_angles(positions: Tensor, dim: int, theta: float) -> Tensor:
    """(S, dim // 2) rotation angles of 1-D RoPE over ``dim`` real dimensions."""
    freqs = 1.0 / torch.pow(theta, torch.arange(0, dim, 2, dtype=torch.float64) / dim)
    return torch.outer(positions.to(torch.float64), freqs)


def video_rope_angles(frames: int, rows: int, cols: int, head_dim: int, theta: float, first_frame: int = 0) -> Tensor:
    """(frames * rows * cols, head_dim // 2) angles of Wan's 3-D RoPE in (f, h, w) token order.

    The head dimension is split into ``head_dim - 4 (head_dim // 6)`` real dims for time and
    ``2 (head_dim // 6)`` each for rows and columns (44 / 42 / 42 at 128), as Wan does.
    """
    per_axis = 2 * (head_dim // 6)
    f, h, w = torch.meshgrid(
        torch.arange(first_frame, first_frame + frames), torch.arange(rows), torch.arange(cols), indexing="ij"
    )
    return torch.cat(
        [
            rope_angles(f.reshape(-1), head_dim - 2 * per_axis, theta),
            rope_angles(h.reshape(-1), per_axis, theta),
            rope_angles(w.reshape(-1), per_axis, theta),
        ],
        dim=1,
    )


def apply_rope(x: Tensor, angles: Tensor) -> Tensor:
    """Rotate consecutive pairs of the last dim of ``x`` (B, heads, S, d) by ``angles`` (S, d/2)."""
    cos = torch.cos(angles).to(x.dtype)
    sin = torch.sin(angles).to(x.dtype)
    x1, x2 = x[..., 0::2], x[..., 1::2]
    return torch.stack([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1).flatten(-2)


def split_heads(x: Tensor, num_heads: int) -> Tensor:
    """(B, S, W) -> (B, heads, S, W / heads)."""
    b, s, w = x.shape
    return x.view(b, s, num_heads, w // num_heads).transpose(1, 2)


def merge_heads(x: Tensor) -> Tensor:
    """(B, heads, S, d) -> (B, S, heads * d)."""
    b, h, s, d = x.shape
    return x.transpose(1, 2).reshape(b, s, h * d)


class SelfAttention(nn.Module):
    """An expert's projections into and out of the shared attention (width W)."""

    def __init__(self, dim: int, width: int, eps: float) -> None:
        super().__init__()
        self.q = nn.Linear(dim, width)
        self.k = nn.Linear(dim, width)
        self.v = nn.Linear(dim, width)
        self.o = nn.Linear(width, dim)
        self.norm_q = RMSNorm(width, eps)
        self.norm_k = RMSNorm(width, eps)


class CrossAttention(nn.Module):
    """Expert-specific cross-attention to the context tokens (no mask, no RoPE, no gate)."""

    def __init__(self, dim: int, width: int, num_heads: int, eps: float) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.q = nn.Linear(dim, width)
        self.k = nn.Linear(dim, width)
        self.v = nn.Linear(dim, width)
        self.o = nn.Linear(width, dim)
        self.norm_q = RMSNorm(width, eps)
        self.norm_k = RMSNorm(width, eps)

    def forward(self, x: Tensor, context: Tensor) -> Tensor:
        """Attend from tokens ``x`` (B, S, D) to ``context`` (B, L, D)."""
        q = split_heads(self.norm_q(self.q(x)), self.num_heads)
        k = split_heads(self.norm_k(self.k(context)), self.num_heads)
        v = split_heads(self.v(context), self.num_heads)
        return self.o(merge_heads(F.scaled_dot_product_attention(q, k, v)))


class Block(nn.Module):
    """One expert's half of a MoT layer: adaLN, QKV, output projection, cross-attention, FFN.

    Args:
        dim: Expert hidden size D_e.
        ffn: Expert FFN size.
        width: Shared attention width W.
        num_heads: Shared number of heads.
        eps: Norm epsilon.
    """

    def __init__(self, dim: int, ffn: int, width: int, num_heads: int, eps: float) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.norm1 = nn.LayerNorm(dim, eps=eps, elementwise_affine=False)
        self.self_attn = SelfAttention(dim, width, eps)
        self.norm3 = nn.LayerNorm(dim, eps=eps, elementwise_affine=True)
        self.cross_attn = CrossAttention(dim, width, num_heads, eps)
        self.norm2 = nn.LayerNorm(dim, eps=eps, elementwise_affine=False)
        self.ffn = nn.Sequential(nn.Linear(dim, ffn), nn.GELU(approximate="tanh"), nn.Linear(ffn, dim))
        self.modulation = nn.Parameter(random_modulation(6, dim))

    def chunks(self, t_mod: Tensor) -> tuple[Tensor, ...]:
        """(shift1, scale1, gate1, shift2, scale2, gate2), each (B, 1, D), from (B, 6, D)."""
        return tuple(c.unsqueeze(1) for c in (self.modulation + t_mod).unbind(dim=1))

    def qkv(self, x: Tensor, mod: tuple[Tensor, ...], angles: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Queries, keys and values (B, heads, S, d) of tokens ``x`` (B, S, D); RoPE on q and k."""
        h = self.norm1(x) * (1 + mod[1]) + mod[0]
        attn = self.self_attn
        q = apply_rope(split_heads(attn.norm_q(attn.q(h)), self.num_heads), angles)
        k = apply_rope(split_heads(attn.norm_k(attn.k(h)), self.num_heads), angles)
        return q, k, split_heads(attn.v(h), self.num_heads)

    def finish(self, x: Tensor, attended: Tensor, mod: tuple[Tensor, ...], context: Tensor) -> Tensor:
        """The rest of the block after the shared attention: gated residual, cross-attention, FFN."""
        x = x + self.self_attn.o(merge_heads(attended)) * mod[2]
        x = x + self.cross_attn(self.norm3(x), context)
        return x + self.ffn(self.norm2(x) * (1 + mod[4]) + mod[3]) * mod[5]
