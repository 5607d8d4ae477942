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
import numbers
from collections.abc import Mapping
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


TEXT_ENCODERS = ("builtin", "t5")
"""Text encoders: the built-in hashed-word table, or T5 from a local directory."""


@dataclasses.dataclass(frozen=True)
class Limit:
    """The declared type and inclusive range of a numeric :class:`MetisConfig` field.

    Attributes:
        kind: ``int`` (a bool, a float or a string is refused, even ``4.0`` or ``"4"``) or
            ``float`` (an int is accepted; NaN and the infinities are never in range).
        low: Smallest allowed value.
        high: Largest allowed value.
        length: For a tuple field, the (fewest, most) elements, each of which then has ``kind``
            and lies in [``low``, ``high``]; None for a scalar field.
    """

    kind: type
    low: float
    high: float
    length: tuple[int, int] | None = None

    def check(self, value: Any, field: str) -> None:
        """Check ``value`` (a list or tuple for a tuple field).

        Raises:
            ValueError: Naming ``field`` (``field[i]`` for an element), what was expected and what
                was found.
        """
        if self.length is None:
            self._check_one(value, field)
            return
        fewest, most = self.length
        if not isinstance(value, (list, tuple)) or not fewest <= len(value) <= most:
            count = str(fewest) if fewest == most else f"{fewest} to {most}"
            raise ValueError(f"{field}: expected a list of {count} {self.describe(plural=True)}, found {_found(value)}")
        for index, item in enumerate(value):
            self._check_one(item, f"{field}[{index}]")

    def describe(self, plural: bool = False) -> str:
        """What a valid value is, in words (``an integer in [1, 128]``)."""
        article, noun = ("an", "integer") if self.kind is int else ("a", "number")
        bounds = f"in [{self.low:g}, {self.high:g}]"
        return f"{noun}s {bounds}" if plural else f"{article} {noun} {bounds}"

    def _check_one(self, value: Any, field: str) -> None:
        if not (self._has_kind(value) and self.low <= value <= self.high):
            raise ValueError(f"{field}: expected {self.describe()}, found {_found(value)}")

    def _has_kind(self, value: Any) -> bool:
        base = numbers.Integral if self.kind is int else numbers.Real
        return isinstance(value, base) and not isinstance(value, bool)


def _found(value: Any) -> str:
    """``value`` as an error message shows it: a repr cut at 60 characters, then its type."""
    text = repr(value)
    text = text if len(text) <= 60 else text[:57] + "..."
    return f"{text} ({type(value).__name__})"


LIMITS: dict[str, Limit] = {
    # field: Limit(type, low, high),  # the paper preset's value
    "image_height": Limit(int, 16, 4096),  # 640
    "image_width": Limit(int, 16, 4096),  # 768
    "num_future_frames": Limit(int, 1, 32),  # 8
    "latent_channels": Limit(int, 1, 512),  # 48
    "spatial_stride": Limit(int, 2, 64),  # 16, a power of 2
    "temporal_group": Limit(int, 1, 32),  # 4
    "codec_channels": Limit(int, 1, 4096, length=(1, 6)),  # (128, 256, 256, 512)
    "patch": Limit(int, 1, 8, length=(3, 3)),  # (1, 2, 2)
    "depth": Limit(int, 1, 128),  # 30
    "num_heads": Limit(int, 1, 256),  # 24
    "head_dim": Limit(int, 2, 512),  # 128, even
    "video_dim": Limit(int, 1, 16384),  # 3072
    "video_ffn": Limit(int, 1, 65536),  # 14336
    "action_dim": Limit(int, 1, 16384),  # 1024
    "action_ffn": Limit(int, 1, 65536),  # 4096
    "text_dim": Limit(int, 1, 16384),  # 4096
    "text_len": Limit(int, 1, 1024),  # 128
    "text_vocab": Limit(int, 2, 2**20),  # 1024 (the tiny table; the paper's T5 has none)
    "freq_dim": Limit(int, 2, 4096),  # 256, even
    "eps": Limit(float, 1e-12, 1e-2),  # 1e-6
    "num_waypoints": Limit(int, 1, 64),  # 8 (fixed by the task)
    "action_channels": Limit(int, 1, 8),  # 3 (fixed by the task)
    "ego_dim": Limit(int, 1, 64),  # 8 (fixed)
    "train_shift": Limit(float, 1e-3, 1e3),  # 5.0
    "infer_shift": Limit(float, 1e-3, 1e3),  # 5.0
    "video_loss_weight": Limit(float, 0.0, 1e3),  # 1.0
    "rope_theta": Limit(float, 1.0, 1e9),  # 10000.0
}
"""Declared type and inclusive range of every numeric :class:`MetisConfig` field.

Checked before anything is built, so a checkpoint's ``config.json`` can neither hang the loader
nor make it exhaust memory. The upper bounds are at least four times the paper preset's values
(its 6B model is the largest this code is meant for; only the action shape, fixed by the task,
and the codec's stage count, fixed by the stride, have less room), and small enough that what a
config describes stays cheap until its weights are compared with it: the model is first built on
the meta device, where each layer costs about 12 ms whatever its widths, so ``depth <= 128``
bounds that build to about 1.5 s; real memory is then allocated only for tensors the weights file
holds, so it is the file's own size. Inference memory does not depend on the weights' size, so
the video sequence (``MAX_VIDEO_TOKENS``) and the shared attention width (``MAX_WIDTH``) are
bounded as well.
"""

MAX_VIDEO_TOKENS = 16384
"""Most video tokens (``latent_frames * tokens_per_frame``) in a sequence; the paper's is 3 * 480."""

MAX_WIDTH = 16384
"""Widest shared attention (``num_heads * head_dim``); the paper's is 24 * 128 = 3072."""

WORDS: dict[str, tuple[str, ...] | None] = {
    "preset": None,
    "task": TASKS,
    "mask": MASKS,
    "text_encoder": TEXT_ENCODERS,
}
"""The string fields: their allowed values (None: any name of 1 to 64 characters)."""


def check_values(values: Mapping[str, Any], prefix: str = "MetisConfig") -> None:
    """Check a full set of :class:`MetisConfig` values: types and ranges first, then how they fit.

    The values may be the raw ones of a JSON document (lists for the tuple fields). Nothing here
    loops over or allocates by a value before its range is checked.

    Args:
        values: Every field's value.
        prefix: What errors name each field after (``MetisConfig``, or ``config.json: model``).

    Raises:
        ValueError: Naming ``prefix.field``, what was expected and what was found.
    """
    for name, limit in LIMITS.items():
        limit.check(values[name], f"{prefix}.{name}")
    for name, choices in WORDS.items():
        _check_word(values[name], choices, f"{prefix}.{name}")
    if not isinstance(values["wan_sign"], bool):
        raise ValueError(f"{prefix}.wan_sign: expected true or false, found {_found(values['wan_sign'])}")
    _check_task_shapes(values, prefix)
    _check_codec(values, prefix)
    _check_widths(values, prefix)
    _check_tokens(values, prefix)


def _check_word(value: Any, choices: tuple[str, ...] | None, field: str) -> None:
    if choices is None:
        if not (isinstance(value, str) and 1 <= len(value) <= 64):
            raise ValueError(f"{field}: expected a name of 1 to 64 characters, found {_found(value)}")
    elif not (isinstance(value, str) and value in choices):
        raise ValueError(f"{field}: expected one of {choices}, found {_found(value)}")


def _check_task_shapes(values: Mapping[str, Any], prefix: str) -> None:
    task, found = values["task"], (values["num_waypoints"], values["action_channels"])
    if found != ACTION_SHAPES[task]:
        raise ValueError(
            f"{prefix}.num_waypoints, action_channels: task {task!r} expects {ACTION_SHAPES[task]}, found {found}"
        )
    if values["ego_dim"] != 8:
        raise ValueError(
            f"{prefix}.ego_dim: expected 8 (command 4, velocity 2, acceleration 2), found {values['ego_dim']}"
        )


def _check_codec(values: Mapping[str, Any], prefix: str) -> None:
    """The codec's stages, the patch and the frame grouping fit the image and the clip."""
    stride, stages, patch = values["spatial_stride"], len(values["codec_channels"]), values["patch"]
    if stride & (stride - 1):
        raise ValueError(
            f"{prefix}.spatial_stride: expected a power of 2 (one codec stage per factor 2), found {stride}"
        )
    if 2**stages != stride:
        raise ValueError(
            f"{prefix}.codec_channels: expected log2(spatial_stride) = {stride.bit_length() - 1} stages, found {stages}"
        )
    if patch[0] != 1:
        raise ValueError(f"{prefix}.patch: expected a temporal patch of 1, found {tuple(patch)}")
    for name, axis in (("image_height", 1), ("image_width", 2)):
        if values[name] % (stride * patch[axis]) != 0:
            raise ValueError(
                f"{prefix}.{name}: expected a multiple of spatial_stride * patch[{axis}] = "
                f"{stride * patch[axis]}, found {values[name]}"
            )
    if values["num_future_frames"] % values["temporal_group"] != 0:
        raise ValueError(
            f"{prefix}.num_future_frames: expected a multiple of temporal_group "
            f"{values['temporal_group']}, found {values['num_future_frames']}"
        )


def _check_widths(values: Mapping[str, Any], prefix: str) -> None:
    """Sizes that are split in halves (RoPE pairs, cos and sin), and the shared attention width."""
    for name in ("head_dim", "freq_dim"):
        if values[name] % 2:
            raise ValueError(f"{prefix}.{name}: expected an even size, found {values[name]}")
    width = values["num_heads"] * values["head_dim"]
    if width > MAX_WIDTH:
        raise ValueError(
            f"{prefix}.num_heads, head_dim: expected num_heads * head_dim <= {MAX_WIDTH}, "
            f"found {values['num_heads']} * {values['head_dim']} = {width}"
        )


def _check_tokens(values: Mapping[str, Any], prefix: str) -> None:
    """The video sequence stays within ``MAX_VIDEO_TOKENS`` (inference memory grows with it)."""
    stride, patch = values["spatial_stride"], values["patch"]
    per_frame = (values["image_height"] // (stride * patch[1])) * (values["image_width"] // (stride * patch[2]))
    frames = 1 + values["num_future_frames"] // values["temporal_group"]
    if frames * per_frame > MAX_VIDEO_TOKENS:
        raise ValueError(
            f"{prefix}.image_height, image_width: expected at most {MAX_VIDEO_TOKENS} video tokens "
            f"(latent frames * tokens per frame), found {frames} * {per_frame} = {frames * per_frame}"
        )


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
        self.validate()  # before the conversion: int("16") or int(16.5) would hide a wrong type
        object.__setattr__(self, "codec_channels", tuple(int(c) for c in self.codec_channels))
        object.__setattr__(self, "patch", tuple(int(p) for p in self.patch))

    def validate(self) -> None:
        """Check every field's type and range (``LIMITS``, ``WORDS``), then that the dimensions fit.

        Raises:
            ValueError: Naming the field (``MetisConfig.depth``), what was expected and what was found.
        """
        check_values({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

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
    def from_dict(cls, data: dict[str, Any], source: str = "config", section: str = "model") -> MetisConfig:
        """Build from a dict (missing fields take the defaults), checking every value first.

        Args:
            data: The fields, as JSON has them (lists for tuples).
            source: The file they come from, named first in every error.
            section: Where in the file they are; errors name ``section.field``.

        Raises:
            ValueError: Naming ``source`` and ``section.field`` (``config.json: model.depth``), what
                was expected and what was found; or the unknown fields.
        """
        where = f"{source}: {section}"
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected an object of MetisConfig fields, found {_found(data)}")
        fields = {f.name: f.default for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise ValueError(f"{where}: unknown MetisConfig fields {unknown}; expected a subset of {sorted(fields)}")
        check_values({**fields, **data}, prefix=where)
        return cls(**data)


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
