"""Metis configurations: one dataclass, two presets (``tiny`` for a CPU, ``paper`` at 6B).

Everything that differs between the presets is a number here; the code is the same.
Shapes follow the Metis paper: a clip is the current front frame plus 8 future frames
at 2 Hz; a causal image codec compresses each frame spatially by ``spatial_stride`` and groups
of ``temporal_group`` future frames into one latent frame, so 9 frames become ``T' = 3`` latent
frames; a (1, 2, 2) patch turns each latent frame into ``tokens_per_frame`` tokens.
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any

MASKS = ("asymmetric", "joint", "isolated")
"""Attention mask variants: they differ only in the A->F and F->A blocks."""

TASKS = ("drive", "walk")
"""What the action expert predicts: ``drive``, 8 poses (x, y, heading) 0.5 s apart (NAVSIM);
``walk``, CityWalker's 5 waypoints (x, y) 1 s apart, conditioned on the target."""

ACTION_SHAPES = {"drive": (8, 3), "walk": (5, 2)}
"""(num_waypoints, action_channels) of each task: the rest of the model is the same code."""

WALK_OVERRIDES = {"task": "walk", "num_waypoints": 5, "action_channels": 2}
"""What turns a driving preset into its walking twin (the same experts, a 5 x 2 action head)."""


@dataclasses.dataclass(frozen=True)
class MetisConfig:
    """The model's dimensions and training/inference defaults.

    Attributes:
        preset: Name of the preset this came from.
        image_height: Model image height in px (camera frames are resized to it).
        image_width: Model image width in px.
        num_future_frames: Future frames supervised by the video loss (at the plan's 2 Hz).
        latent_channels: Channels of the codec's latent (C_lat).
        spatial_stride: Codec downsampling factor per side.
        temporal_group: Future frames per latent frame (the codec's temporal compression).
        codec_channels: Widths of the codec's stride-2 conv stages (one stage per factor 2).
        patch: (f, h, w) patch of the video expert's patch embedding.
        depth: Layers of each expert (both experts have the same depth).
        num_heads: Attention heads, shared by both experts.
        head_dim: Head dimension, shared by both experts.
        video_dim: Hidden size of the video generation expert (D_v).
        video_ffn: FFN size of the video expert.
        action_dim: Hidden size of the action expert (D_a).
        action_ffn: FFN size of the action expert.
        text_dim: Width of the raw context tokens (text encoder output and ego token).
        text_len: Text tokens (padded or truncated).
        text_vocab: Vocabulary of the built-in hashed-word text encoder.
        text_encoder: ``builtin`` or ``t5`` (a T5 encoder from a local directory).
        freq_dim: Sinusoidal timestep embedding width.
        eps: LayerNorm and RMSNorm epsilon.
        num_waypoints: Plan poses (8 at 0.5 s).
        action_channels: Values per pose (x, y, heading).
        ego_dim: Ego-status vector: command one-hot (4), velocity (2), acceleration (2).
        mask: Attention mask variant, one of ``MASKS``.
        train_shift: Timestep shift of the training sampler (1 = uniform).
        infer_shift: Timestep shift of the inference schedule.
        wan_sign: The network predicts Wan's ``noise - data`` (the velocity is its negative).
        video_loss_weight: lambda in L = L_action + lambda * L_video.
        rope_theta: RoPE base.
        task: ``drive`` or ``walk`` (see ``TASKS``); fixes the action shape and what the 8 ego
            inputs mean (driving: command one-hot, velocity, acceleration; walking: the target's
            bearing and distance, velocity, the target in the walker's frame).
    """

    preset: str = "tiny"
    image_height: int = 64
    image_width: int = 64
    num_future_frames: int = 8
    latent_channels: int = 16
    spatial_stride: int = 8
    temporal_group: int = 4
    codec_channels: tuple[int, ...] = (16, 32, 64)
    patch: tuple[int, int, int] = (1, 2, 2)
    depth: int = 4
    num_heads: int = 4
    head_dim: int = 48
    video_dim: int = 192
    video_ffn: int = 768
    action_dim: int = 128
    action_ffn: int = 512
    text_dim: int = 64
    text_len: int = 16
    text_vocab: int = 1024
    text_encoder: str = "builtin"
    freq_dim: int = 64
    eps: float = 1e-6
    num_waypoints: int = 8
    action_channels: int = 3
    ego_dim: int = 8
    mask: str = "asymmetric"
    train_shift: float = 1.0
    infer_shift: float = 1.0
    wan_sign: bool = True
    video_loss_weight: float = 1.0
    rope_theta: float = 10000.0
    task: str = "drive"

    def __post_init__(self) -> None:
        object.__setattr__(self, "codec_channels", tuple(int(c) for c in self.codec_channels))
        object.__setattr__(self, "patch", tuple(int(p) for p in self.patch))
        self.validate()

    def validate(self) -> None:
        """Check that the dimensions fit together.

        Raises:
            ValueError: Naming the field, what was expected and what was found.
        """
        if self.task not in TASKS:
            raise ValueError(f"MetisConfig.task: expected one of {TASKS}, found {self.task!r}")
        if (self.num_waypoints, self.action_channels) != ACTION_SHAPES[self.task]:
            raise ValueError(
                f"MetisConfig.num_waypoints, action_channels: task {self.task!r} expects "
                f"{ACTION_SHAPES[self.task]}, found {(self.num_waypoints, self.action_channels)}"
            )
        if self.mask not in MASKS:
            raise ValueError(f"MetisConfig.mask: expected one of {MASKS}, found {self.mask!r}")
        if self.text_encoder not in ("builtin", "t5"):
            raise ValueError(f"MetisConfig.text_encoder: expected 'builtin' or 't5', found {self.text_encoder!r}")
        if 2 ** len(self.codec_channels) != self.spatial_stride:
            raise ValueError(
                f"MetisConfig.codec_channels: expected log2(spatial_stride) = "
                f"{self.spatial_stride.bit_length() - 1} stages, found {len(self.codec_channels)}"
            )
        for name, size in (("image_height", self.image_height), ("image_width", self.image_width)):
            if size % (self.spatial_stride * self.patch[1]) != 0:
                raise ValueError(
                    f"MetisConfig.{name}: expected a multiple of spatial_stride * patch = "
                    f"{self.spatial_stride * self.patch[1]}, found {size}"
                )
        if self.num_future_frames % self.temporal_group != 0:
            raise ValueError(
                f"MetisConfig.num_future_frames: expected a multiple of temporal_group "
                f"{self.temporal_group}, found {self.num_future_frames}"
            )
        if self.patch[0] != 1:
            raise ValueError(f"MetisConfig.patch: expected a temporal patch of 1, found {self.patch}")
        if self.head_dim % 2:
            raise ValueError(f"MetisConfig.head_dim: expected an even size, found {self.head_dim}")
        if self.ego_dim != 8:
            raise ValueError(
                f"MetisConfig.ego_dim: expected 8 (command 4, velocity 2, acceleration 2), found {self.ego_dim}"
            )

    @property
    def width(self) -> int:
        """Shared attention width W = num_heads * head_dim."""
        return self.num_heads * self.head_dim

    @property
    def latent_frames(self) -> int:
        """Latent frames T' (the current frame alone, then groups of future frames)."""
        return 1 + self.num_future_frames // self.temporal_group

    @property
    def latent_size(self) -> tuple[int, int]:
        """(h', w') of the latent grid."""
        return self.image_height // self.spatial_stride, self.image_width // self.spatial_stride

    @property
    def token_grid(self) -> tuple[int, int]:
        """(h, w) tokens per latent frame after patchifying."""
        h, w = self.latent_size
        return h // self.patch[1], w // self.patch[2]

    @property
    def tokens_per_frame(self) -> int:
        """Video tokens per latent frame (N_c)."""
        h, w = self.token_grid
        return h * w

    @property
    def num_future_tokens(self) -> int:
        """Future-video tokens N_f."""
        return (self.latent_frames - 1) * self.tokens_per_frame

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (lists for tuples).

        ``task`` is left out when it is ``drive``: driving checkpoints and run configs written
        before walking existed keep their bytes and hashes.
        """
        return {
            f.name: list(v) if isinstance(v, tuple) else v
            for f in dataclasses.fields(self)
            for v in [getattr(self, f.name)]
            if not (f.name == "task" and v == "drive")
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> MetisConfig:
        """Build from a dict, rejecting unknown fields.

        Raises:
            ValueError: Naming ``source`` and the unknown or invalid field.
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{source}: unknown MetisConfig fields {unknown}; expected a subset of {sorted(known)}")
        try:
            return cls(**data)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: {err}") from err


PRESETS: dict[str, MetisConfig] = {
    # ~4.2M MoT parameters: trains on a 2-core CPU, and the fp32 checkpoint (MoT, codec and
    # text table) stays under 25 MB.
    "tiny": MetisConfig(),
    # Wan2.2-TI2V-5B as the video expert (3072 wide, 30 layers, 24 x 128 heads, FFN 14336,
    # umT5-XXL 4096-d text, 48-channel latent at stride 16) plus a 1024-wide action expert;
    # about 6.0B parameters in the MoT, as in the paper.
    "paper": MetisConfig(
        preset="paper",
        image_height=640,
        image_width=768,
        latent_channels=48,
        spatial_stride=16,
        codec_channels=(128, 256, 256, 512),
        depth=30,
        num_heads=24,
        head_dim=128,
        video_dim=3072,
        video_ffn=14336,
        action_dim=1024,
        action_ffn=4096,
        text_dim=4096,
        text_len=128,
        text_encoder="t5",
        freq_dim=256,
        train_shift=5.0,
        infer_shift=5.0,
    ),
}


def preset(name: str, **overrides: Any) -> MetisConfig:
    """A preset by name, optionally with fields replaced.

    Raises:
        KeyError: Unknown preset, with close matches.
    """
    if name not in PRESETS:
        close = difflib.get_close_matches(name, list(PRESETS), n=2)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise KeyError(f"unknown Metis preset {name!r}{hint} Known presets: {', '.join(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides) if overrides else PRESETS[name]


def training_config(
    name: str,
    *,
    mask: str = "asymmetric",
    video_loss_weight: float = 1.0,
    image_size: int | None = None,
    action_dim: int | None = None,
    task: str = "drive",
) -> MetisConfig:
    """A preset with the factors ``metis-eval train`` (and the ablation) set on it.

    Args:
        name: Preset name.
        mask: Attention mask.
        video_loss_weight: lambda (0: no co-training with video).
        image_size: Square model input in px (None: the preset's).
        action_dim: Action-expert width; its FFN is 4x, as in both presets (None: the preset's).
        task: ``drive`` or ``walk`` (the walking twin: ``WALK_OVERRIDES``).

    Raises:
        KeyError: Unknown preset, with close matches.
        ValueError: Naming the ``MetisConfig`` field that does not fit.
    """
    overrides: dict[str, Any] = {"mask": mask, "video_loss_weight": video_loss_weight}
    if image_size is not None:
        overrides |= {"image_height": image_size, "image_width": image_size}
    if action_dim is not None:
        overrides |= {"action_dim": action_dim, "action_ffn": 4 * action_dim}
    if task == "walk":
        overrides |= WALK_OVERRIDES
    elif task != "drive":
        raise ValueError(f"MetisConfig.task: expected one of {TASKS}, found {task!r}")
    return preset(name, **overrides)
