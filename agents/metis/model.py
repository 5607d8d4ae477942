"""The Metis Mixture-of-Transformers: a video generation expert and an action expert.

The sequence is ``[C | F | A]``: clean current-frame latent tokens, noisy future-frame latent
tokens and noisy action tokens (METIS_MODEL.md 1.1). Each layer pairs block ``l`` of the video
expert (which owns C and F) with block ``l`` of the action expert (which owns A); their
queries, keys and values meet in one attention under the mask of section 1.2:

=========  ===  =====================  =====================
query      C    F                      A
=========  ===  =====================  =====================
C          1    0                      0
F          1    1                      1 (0 if ``isolated``)
A          1    0 (1 if ``joint``)     1
=========  ===  =====================  =====================

Two implementations compute it: ``blockwise`` (the default) runs one dense attention per query
block over the key blocks it may see, so the action rows are *the same arithmetic* whether F is
present or not and whether C's keys come from a cache; ``masked`` runs one attention over the
whole sequence with the boolean mask (tested to agree).

The video expert's segments C and F are projected separately: C carries the clean timestep and F
the video noise level (Wan2.2-TI2V's per-token timesteps), so C never depends on F, A or the
noise levels and its per-layer keys and values can be computed once per plan.
"""

from __future__ import annotations

import dataclasses
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from agents.metis.config import MetisConfig
from agents.metis.layers import Block, random_modulation, rope_angles, sinusoidal_embedding, video_rope_angles

ATTENTION_PATHS = ("blockwise", "masked")


def attention_mask(num_current: int, num_future: int, num_actions: int, mask: str) -> Tensor:
    """The (S, S) boolean mask over ``[C | F | A]`` (True = may attend), rows are queries."""
    c, f, a = num_current, num_future, num_actions
    allowed = torch.zeros(c + f + a, c + f + a, dtype=torch.bool)
    allowed[:, :c] = True  # every block sees the current frame
    allowed[c : c + f, c : c + f] = True
    allowed[c + f :, c + f :] = True
    allowed[c + f :, c : c + f] = mask == "joint"  # A -> F
    allowed[c : c + f, c + f :] = mask != "isolated"  # F -> A
    return allowed


def visible_blocks(mask: str) -> dict[str, tuple[str, ...]]:
    """For each query block, the key blocks it may attend, in sequence order."""
    return {
        "c": ("c",),
        "f": ("c", "f") if mask == "isolated" else ("c", "f", "a"),
        "a": ("c", "f", "a") if mask == "joint" else ("c", "a"),
    }


class _Expert(nn.Module):
    """What both experts have: context and timestep embeddings, a stack of blocks."""

    def __init__(self, config: MetisConfig, dim: int, ffn: int) -> None:
        super().__init__()
        self.dim = dim
        self.freq_dim = config.freq_dim
        self.text_embedding = nn.Sequential(
            nn.Linear(config.text_dim, dim), nn.GELU(approximate="tanh"), nn.Linear(dim, dim)
        )
        self.time_embedding = nn.Sequential(nn.Linear(config.freq_dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        self.time_projection = nn.Sequential(nn.SiLU(), nn.Linear(dim, 6 * dim))
        self.blocks = nn.ModuleList(
            Block(dim, ffn, config.width, config.num_heads, config.eps) for _ in range(config.depth)
        )

    def timestep(self, t_net: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """(time embedding (B, D), block modulation (B, 6, D)) of network timesteps (B,)."""
        e = self.time_embedding(sinusoidal_embedding(t_net, self.freq_dim).to(dtype))
        return e, self.time_projection(e).unflatten(1, (6, self.dim))


class VideoHead(nn.Module):
    """Wan's output head: modulated LayerNorm, then a linear map to one patch of latent."""

    def __init__(self, dim: int, out: int, eps: float) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim, eps=eps, elementwise_affine=False)
        self.head = nn.Linear(dim, out)
        self.modulation = nn.Parameter(random_modulation(2, dim))

    def forward(self, x: Tensor, e: Tensor) -> Tensor:
        """Head output (B, S, C_lat * 4) of tokens ``x`` with time embedding ``e`` (B, D)."""
        shift, scale = (self.modulation + e.unsqueeze(1)).unbind(dim=1)
        return self.head(self.norm(x) * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1))


class VideoExpert(_Expert):
    """The video generation expert, with Wan2.2's parameter names."""

    def __init__(self, config: MetisConfig) -> None:
        super().__init__(config, config.video_dim, config.video_ffn)
        self.patch_embedding = nn.Conv3d(
            config.latent_channels, config.video_dim, kernel_size=config.patch, stride=config.patch
        )
        self.head = VideoHead(config.video_dim, config.latent_channels * math.prod(config.patch), config.eps)


class ActionExpert(_Expert):
    """The action expert: same depth, heads and head dim as the video expert, narrower."""

    def __init__(self, config: MetisConfig) -> None:
        super().__init__(config, config.action_dim, config.action_ffn)
        self.action_encoder = nn.Linear(config.action_channels, config.action_dim)
        self.head = nn.Linear(config.action_dim, config.action_channels)


@dataclasses.dataclass
class Conditioning:
    """Per-forward conditioning, computed once and shared by every layer.

    Attributes:
        ctx_v: (B, L + 1, D_v) context tokens as the video expert sees them.
        ctx_a: (B, L + 1, D_a) context tokens as the action expert sees them.
        e_c, mod_c: Clean-timestep embedding (B, D_v) and modulation (B, 6, D_v) of C.
        e_f, mod_f: The same for F at the video noise level (None without F).
        mod_a: (B, 6, D_a) action modulation (None without A).
    """

    ctx_v: Tensor
    ctx_a: Tensor
    e_c: Tensor
    mod_c: Tensor
    e_f: Tensor | None = None
    mod_f: Tensor | None = None
    mod_a: Tensor | None = None


@dataclasses.dataclass
class CurrentFrameCache:
    """The current frame's per-layer keys and values, computed once per plan (section 4.2).

    Attributes:
        keys: Per layer, (B, heads, N_c, d) post-RoPE keys of C.
        values: Per layer, (B, heads, N_c, d) values of C.
        ctx_raw: (B, L + 1, text_dim) raw context.
        conditioning: Context projections and C's modulation.
    """

    keys: list[Tensor]
    values: list[Tensor]
    ctx_raw: Tensor
    conditioning: Conditioning

    def repeat(self, n: int) -> CurrentFrameCache:
        """Each sample repeated ``n`` times along the batch (for best-of-N)."""

        def rep(x: Tensor) -> Tensor:
            return x.repeat_interleave(n, dim=0)

        cond = self.conditioning
        return CurrentFrameCache(
            [rep(k) for k in self.keys],
            [rep(v) for v in self.values],
            rep(self.ctx_raw),
            Conditioning(rep(cond.ctx_v), rep(cond.ctx_a), rep(cond.e_c), rep(cond.mod_c)),
        )


@dataclasses.dataclass
class Hidden:
    """Final (pre-head) hidden states of each block, plus every layer's if requested.

    Attributes:
        c: (B, N_c, D_v) or None (when C came from a cache).
        f: (B, N_f, D_v) or None.
        a: (B, 8, D_a) or None.
        layers: Per layer, the (c, f, a) outputs.
    """

    c: Tensor | None
    f: Tensor | None
    a: Tensor | None
    layers: list[tuple[Tensor | None, Tensor | None, Tensor | None]] = dataclasses.field(default_factory=list)


class MetisModel(nn.Module):
    """The MoT: ``video`` (Wan names), ``action`` and the ego-state encoder.

    Args:
        config: Dimensions and mask variant.
    """

    def __init__(self, config: MetisConfig) -> None:
        super().__init__()
        self.config = config
        self.video = VideoExpert(config)
        self.action = ActionExpert(config)
        self.ego_encoder = nn.Linear(config.ego_dim, config.text_dim)
        if not self.ego_encoder.weight.is_meta:  # no values to set, and meta normal_ imports torch._dynamo
            self.init_weights()

    def init_weights(self) -> None:
        """Wan's initialisation: Xavier linears, small-normal embeddings, zero output heads."""
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
        for expert in (self.video, self.action):
            for module in (*expert.text_embedding, *expert.time_embedding):
                if isinstance(module, nn.Linear):
                    nn.init.normal_(module.weight, std=0.02)
        nn.init.xavier_uniform_(self.video.patch_embedding.weight.flatten(1))
        nn.init.zeros_(self.video.head.head.weight)
        nn.init.zeros_(self.action.head.weight)

    # ---- inputs ----------------------------------------------------------------------------

    def context(self, text: Tensor, ego: Tensor) -> Tensor:
        """(B, L + 1, text_dim): the text tokens with the ego-state token appended."""
        return torch.cat([text, self.ego_encoder(ego).unsqueeze(1)], dim=1)

    def embed_video(self, latents: Tensor) -> Tensor:
        """(B, C_lat, T, h', w') latents -> (B, T * N_c, D_v) contiguous tokens in (f, h, w) order."""
        return self.video.patch_embedding(latents.contiguous()).flatten(2).transpose(1, 2).contiguous()

    def embed_clip(self, latents: Tensor) -> tuple[Tensor, Tensor]:
        """C and F tokens of a clip, embedded separately.

        Embedding the current frame on its own is what :meth:`prefill` does; doing the same here
        keeps C's tokens bit-identical between training, the full forward and the cache.
        """
        return self.embed_video(latents[:, :, :1]), self.embed_video(latents[:, :, 1:])

    def embed_actions(self, actions: Tensor) -> Tensor:
        """(B, 8, 3) normalised poses -> (B, 8, D_a) tokens."""
        return self.action.action_encoder(actions)

    def unpatchify(self, tokens: Tensor, frames: int) -> Tensor:
        """(B, frames * N_c, C_lat * 4) head outputs -> (B, C_lat, frames, h', w')."""
        cfg = self.config
        (h, w), (pf, ph, pw) = cfg.token_grid, cfg.patch
        x = tokens.view(tokens.shape[0], frames, h, w, pf, ph, pw, cfg.latent_channels)
        return x.permute(0, 7, 1, 4, 2, 5, 3, 6).reshape(
            tokens.shape[0], cfg.latent_channels, frames * pf, h * ph, w * pw
        )

    def conditioning(self, ctx_raw: Tensor, s_v: Tensor | None, s_a: Tensor | None) -> Conditioning:
        """Context projections and modulations; ``s`` is the flow time (0 noise, 1 data)."""
        dtype = ctx_raw.dtype
        clean = torch.zeros(ctx_raw.shape[0], dtype=dtype, device=ctx_raw.device)
        e_c, mod_c = self.video.timestep(clean, dtype)
        cond = Conditioning(self.video.text_embedding(ctx_raw), self.action.text_embedding(ctx_raw), e_c, mod_c)
        if s_v is not None:
            cond.e_f, cond.mod_f = self.video.timestep(network_time(s_v), dtype)
        if s_a is not None:
            cond.mod_a = self.action.timestep(network_time(s_a), dtype)[1]
        return cond

    def rope(self) -> dict[str, Tensor]:
        """RoPE angles of C, F (3-D over frame, row, column) and A (1-D over the waypoint)."""
        cfg = self.config
        h, w = cfg.token_grid
        return {
            "c": video_rope_angles(1, h, w, cfg.head_dim, cfg.rope_theta),
            "f": video_rope_angles(cfg.latent_frames - 1, h, w, cfg.head_dim, cfg.rope_theta, first_frame=1),
            "a": rope_angles(torch.arange(cfg.num_waypoints), cfg.head_dim, cfg.rope_theta),
        }

    # ---- the shared attention ------------------------------------------------------------

    def _attend(self, qkv: dict[str, tuple[Tensor, Tensor, Tensor]], path: str) -> dict[str, Tensor]:
        """Outputs of the query blocks present in ``qkv`` (keys "c", "f", "a"; C may be keys only)."""
        if path == "masked":
            return self._attend_masked(qkv)
        visible = visible_blocks(self.config.mask)
        out = {}
        for block, (q, _, _) in qkv.items():
            if q is None:
                continue
            keys = [b for b in visible[block] if b in qkv]
            k = torch.cat([qkv[b][1] for b in keys], dim=2)
            v = torch.cat([qkv[b][2] for b in keys], dim=2)
            out[block] = F.scaled_dot_product_attention(q, k, v)
        return out

    def _attend_masked(self, qkv: dict[str, tuple[Tensor, Tensor, Tensor]]) -> dict[str, Tensor]:
        if qkv["c"][0] is None:
            raise ValueError("the masked attention path needs C's queries; use the blockwise path with a cache")
        order = [b for b in ("c", "f", "a") if b in qkv]
        sizes = [qkv[b][0].shape[2] for b in order]
        full = dict(zip(order, sizes, strict=True))
        mask = attention_mask(full.get("c", 0), full.get("f", 0), full.get("a", 0), self.config.mask)
        q, k, v = (torch.cat([qkv[b][i] for b in order], dim=2) for i in range(3))
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask.to(q.device))
        return dict(zip(order, out.split(sizes, dim=2), strict=True))

    def _layer(
        self,
        index: int,
        x: dict[str, Tensor],
        cond: Conditioning,
        rope: dict[str, Tensor],
        path: str,
        cached: tuple[Tensor, Tensor] | None = None,
    ) -> dict[str, Tensor]:
        """One MoT layer over the blocks in ``x``; C's keys and values may come from ``cached``."""
        video, action = self.video.blocks[index], self.action.blocks[index]
        mods = {"c": video.chunks(cond.mod_c)}
        if "f" in x:
            mods["f"] = video.chunks(cond.mod_f)
        if "a" in x:
            mods["a"] = action.chunks(cond.mod_a)
        qkv = {b: (action if b == "a" else video).qkv(x[b], mods[b], rope[b]) for b in x}
        if cached is not None:
            qkv["c"] = (None, *cached)
        attended = self._attend(qkv, path)
        ctx = {"c": cond.ctx_v, "f": cond.ctx_v, "a": cond.ctx_a}
        return {b: (action if b == "a" else video).finish(x[b], attended[b], mods[b], ctx[b]) for b in x}

    def forward_tokens(
        self,
        tokens: dict[str, Tensor],
        cond: Conditioning,
        *,
        path: str = "blockwise",
        cache: CurrentFrameCache | None = None,
        keep_layers: bool = False,
    ) -> Hidden:
        """Run every layer on embedded tokens.

        Args:
            tokens: Any of ``c`` (B, N_c, D_v), ``f`` (B, N_f, D_v), ``a`` (B, 8, D_a); omit ``c``
                when ``cache`` holds its keys and values.
            cond: From :meth:`conditioning`.
            path: ``blockwise`` or ``masked`` (masked needs ``c``).
            cache: C's per-layer keys and values from :meth:`prefill`.
            keep_layers: Keep every layer's outputs (for the dependence tests).
        """
        if path not in ATTENTION_PATHS:
            raise ValueError(f"path: expected one of {ATTENTION_PATHS}, found {path!r}")
        if ("c" in tokens) == (cache is not None):
            raise ValueError("forward_tokens: pass either the current-frame tokens 'c' or a cache, not both")
        rope = {b: r.to(next(iter(tokens.values())).device) for b, r in self.rope().items()}
        x, hidden = dict(tokens), Hidden(None, None, None)
        for index in range(self.config.depth):
            cached = (cache.keys[index], cache.values[index]) if cache is not None else None
            x = self._layer(index, x, cond, rope, path, cached)
            if keep_layers:
                hidden.layers.append((x.get("c"), x.get("f"), x.get("a")))
        hidden.c, hidden.f, hidden.a = x.get("c"), x.get("f"), x.get("a")
        return hidden

    # ---- training and inference entry points ----------------------------------------------

    def forward(
        self, latents: Tensor, s_v: Tensor, actions: Tensor, s_a: Tensor, ctx_raw: Tensor, path: str = "blockwise"
    ) -> tuple[Tensor, Tensor]:
        """The training forward over ``[C | F | A]``.

        Args:
            latents: (B, C_lat, T', h', w') normalised latents, frame 0 clean, the rest noisy.
            s_v: (B,) flow time of the future frames (0 noise, 1 data).
            actions: (B, 8, 3) noisy normalised poses.
            s_a: (B,) flow time of the actions.
            ctx_raw: (B, L + 1, text_dim) from :meth:`context`.
            path: Attention implementation.

        Returns:
            (network video output (B, C_lat, T', h', w'), network action output (B, 8, 3)), in the
            network's sign convention (see :func:`agents.metis.flow.velocity`).
        """
        current, future = self.embed_clip(latents)
        tokens = {"c": current, "f": future, "a": self.embed_actions(actions)}
        cond = self.conditioning(ctx_raw, s_v, s_a)
        hidden = self.forward_tokens(tokens, cond, path=path)
        head = self.video.head
        out_c, out_f = head(hidden.c, cond.e_c), head(hidden.f, cond.e_f)
        video_out = self.unpatchify(torch.cat([out_c, out_f], dim=1), self.config.latent_frames)
        return video_out, self.action.head(hidden.a)

    def prefill(self, current: Tensor, ctx_raw: Tensor) -> CurrentFrameCache:
        """Run the video expert on C alone and keep every layer's keys and values.

        Args:
            current: (B, C_lat, 1, h', w') normalised latent of the current frame.
            ctx_raw: (B, L + 1, text_dim).
        """
        cond = self.conditioning(ctx_raw, None, None)
        rope = self.rope()["c"].to(current.device)
        x = self.embed_video(current)
        keys, values = [], []
        for index, block in enumerate(self.video.blocks):
            mod = block.chunks(cond.mod_c)
            q, k, v = block.qkv(x, mod, rope)
            keys.append(k)
            values.append(v)
            if index + 1 < len(self.video.blocks):  # the last layer's C outputs are never read
                x = block.finish(x, F.scaled_dot_product_attention(q, k, v), mod, cond.ctx_v)
        return CurrentFrameCache(keys, values, ctx_raw, cond)

    def action_output(self, cache: CurrentFrameCache, actions: Tensor, s_a: Tensor) -> Tensor:
        """Network action output (B, 8, 3) for noisy actions, attending the cached current frame."""
        cond = dataclasses.replace(cache.conditioning, mod_a=self.action.timestep(network_time(s_a), actions.dtype)[1])
        hidden = self.forward_tokens({"a": self.embed_actions(actions)}, cond, cache=cache)
        return self.action.head(hidden.a)

    def joint_output(
        self, cache: CurrentFrameCache, future: Tensor, s_v: Tensor, actions: Tensor, s_a: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Network outputs for future latents (B, C_lat, T' - 1, h', w') and actions together."""
        dtype = actions.dtype
        cond = dataclasses.replace(cache.conditioning)
        cond.e_f, cond.mod_f = self.video.timestep(network_time(s_v), dtype)
        cond.mod_a = self.action.timestep(network_time(s_a), dtype)[1]
        tokens = {"f": self.embed_video(future), "a": self.embed_actions(actions)}
        hidden = self.forward_tokens(tokens, cond, cache=cache)
        video_out = self.unpatchify(self.video.head(hidden.f, cond.e_f), self.config.latent_frames - 1)
        return video_out, self.action.head(hidden.a)


def network_time(s: Tensor) -> Tensor:
    """Wan's network timestep ``1000 (1 - s)`` of flow time ``s`` (0 noise, 1 data)."""
    return 1000.0 * (1.0 - s)


def count_parameters(module: nn.Module) -> int:
    """Number of parameters (works on the meta device)."""
    return sum(p.numel() for p in module.parameters())
