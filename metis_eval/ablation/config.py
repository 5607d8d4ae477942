"""Ablation configs: one training budget, a default variant and one-factor changes of it, from TOML.

A config (``configs/ablation.toml``) has a ``[train]`` table (the budget every variant gets), a
``[score]`` table (where and how every checkpoint is scored), ``[[variants]]`` (the first is the
default; every other one changes exactly one factor of it) and an optional ``[quick]`` table whose
``train`` and ``score`` tables replace fields for ``--quick`` (the same pipeline at mini scale).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from agents.metis.config import MASKS
from metis_eval.leaderboard.config import LeaderboardConfigError, expect_type, read_toml, reject_unknown
from metis_eval.names import safe_name

FACTORS = ("mask", "video_loss_weight", "action_dim", "image_size")
"""What a variant may change (each maps onto one ``metis-eval train`` flag)."""


@dataclasses.dataclass(frozen=True)
class TrainBudget:
    """What every variant's training gets (the same for all of them).

    Attributes:
        suite: Training suite (generated on demand if missing).
        num_scenes: First N scenes of the suite (None: all).
        steps: MoT optimiser steps.
        codec_steps: Codec steps before them.
        batch_size: Samples per step.
        seed: Initialisation, batches and noise.
        workers: Processes rendering the training clips.
        threads: torch CPU threads of the training process (None: torch's default).
        save_every: Resumable state every N steps (an interrupted ablation continues from there).
        cache_dir: Where rendered training clips are cached (None: ``<out>/training-data``).
        isolate: Train each variant in a process of its own (``metis-eval train``); false runs
            the same command line in the calling process, which imports torch once for all the
            variants (the quick run: seconds per variant) but shares its fate with the caller.
    """

    suite: str = "navtrain"
    num_scenes: int | None = None
    steps: int = 1000
    codec_steps: int = 500
    batch_size: int = 32
    seed: int = 0
    workers: int = 1
    threads: int | None = None
    save_every: int = 250
    cache_dir: str | None = None
    isolate: bool = True


@dataclasses.dataclass(frozen=True)
class Scoring:
    """How every trained variant is scored.

    Attributes:
        suites: Suites to score on.
        modes: ``pseudo`` and/or ``closed-loop``.
        steps: Denoising steps of every variant's entry.
        default_steps: Further step counts at which the default variant alone is scored.
        num_scenes: First N scenes of each suite (None: all).
        workers: Scoring processes.
        batch_size: Scenes in lockstep per worker.
        threads: torch threads per worker.
        isolate: Score in worker processes (as the CLI always does); false scores in the calling
            process, which starts faster (the quick run) but shares its fate with the caller.
    """

    suites: tuple[str, ...] = ("navtest",)
    modes: tuple[str, ...] = ("pseudo", "closed-loop")
    steps: int = 10
    default_steps: tuple[int, ...] = (1, 2, 5)
    num_scenes: int | None = None
    workers: int = 1
    batch_size: int = 8
    threads: int = 1
    isolate: bool = True


@dataclasses.dataclass(frozen=True)
class Variant:
    """One trained model of the ablation.

    Attributes:
        name: Row name (also its checkpoint folder, sanitised).
        mask: Attention mask.
        video_loss_weight: lambda (0: no co-training with video).
        action_dim: Action-expert width (None: the preset's); its FFN is 4x.
        image_size: Model input size in px (None: the preset's).
        paper: The paper's figure for the same comparison (free text, shown in the table).
    """

    name: str
    mask: str = "asymmetric"
    video_loss_weight: float = 1.0
    action_dim: int | None = None
    image_size: int | None = None
    paper: str = ""

    def changes(self, default: Variant) -> list[str]:
        """The factors in which this variant differs from ``default``."""
        return [f for f in FACTORS if getattr(self, f) != getattr(default, f)]

    def train_flags(self) -> list[str]:
        """This variant's ``metis-eval train`` flags."""
        flags = ["--mask", self.mask, "--video-loss-weight", repr(float(self.video_loss_weight))]
        if self.action_dim is not None:
            flags += ["--action-dim", str(self.action_dim)]
        if self.image_size is not None:
            flags += ["--image-size", str(self.image_size)]
        return flags


@dataclasses.dataclass(frozen=True)
class Row:
    """One row of the ablation's table: a trained variant scored at some number of denoising steps.

    Attributes:
        name: Row name (also the leaderboard entry's name and folder).
        variant: The checkpoint it scores.
        steps: Denoising steps.
        primary: The variant's own row (at the scoring steps), not one of the default's extra step counts.
    """

    name: str
    variant: Variant
    steps: int
    primary: bool


@dataclasses.dataclass(frozen=True)
class Ablation:
    """A parsed ablation config.

    Attributes:
        name: Title.
        source: The TOML file.
        out: Output directory: ``checkpoints/<variant>``, ``scores/`` (a leaderboard) and
            ``ablation.{md,json}``.
        root: Where suites live (None: the default).
        train: The training budget.
        score: The scoring set-up.
        variants: The default first, then one-factor changes of it.
        quick: Whether this is the ``--quick`` variant.
        note: Free text printed under the tables (e.g. the paper's figures for the step counts).
    """

    name: str
    source: Path
    out: Path
    root: str | None
    train: TrainBudget
    score: Scoring
    variants: tuple[Variant, ...]
    quick: bool = False
    note: str = ""

    @property
    def default(self) -> Variant:
        """The variant every other is compared with."""
        return self.variants[0]

    def rows(self) -> tuple[Row, ...]:
        """Every variant at the scoring steps, then the default at each further step count."""
        rows = [Row(v.name, v, self.score.steps, True) for v in self.variants]
        for k in self.score.default_steps:
            rows.append(Row(f"{self.default.name}, {k} step{'' if k == 1 else 's'}", self.default, k, False))
        return tuple(rows)

    def checkpoint_dir(self, variant: Variant) -> Path:
        """Where a variant's checkpoint (and its resumable training state) lives."""
        return self.out / "checkpoints" / safe_name(variant.name)

    def cache_dir(self) -> Path:
        """Where training clips are cached."""
        return Path(self.train.cache_dir) if self.train.cache_dir else self.out / "training-data"


_TOP = {"name", "out", "root", "train", "score", "variants", "quick", "note"}


def _table(path: Path, where: str, data: Any, cls: type) -> dict[str, Any]:
    """A TOML table's fields for ``cls``, type-checked against the dataclass defaults."""
    expect_type(path, where, data, dict, "a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    reject_unknown(path, where, set(data), set(fields))
    out = {}
    for key, value in data.items():
        default = fields[key].default
        out[key] = _field(path, f"{where}.{key}", value, default)
    return out


def _field(path: Path, where: str, value: Any, default: Any) -> Any:
    """One field, of the same kind as its default (lists become tuples; None defaults take int or str)."""
    if isinstance(default, tuple):
        return tuple(expect_type(path, where, value, list, "a list"))
    if isinstance(default, bool):
        return expect_type(path, where, value, bool, "true or false")
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise LeaderboardConfigError(f"{path}: {where}: expected a number, found {value!r}")
        return float(value)
    if isinstance(default, int):
        return expect_type(path, where, value, int, "an integer")
    if isinstance(default, str):
        return expect_type(path, where, value, str, "a string")
    if isinstance(value, bool) or not isinstance(value, int | str):  # an optional int or path
        raise LeaderboardConfigError(f"{path}: {where}: expected an integer or a string, found {value!r}")
    return value


def _variants(path: Path, data: Any) -> tuple[Variant, ...]:
    """The ``[[variants]]``: unique names, valid masks, each one factor away from the first."""
    if not isinstance(data, list) or len(data) < 1:
        raise LeaderboardConfigError(f"{path}: variants: expected at least one [[variants]] table, found {data!r}")
    variants = []
    for i, table in enumerate(data):
        fields = _table(path, f"variants[{i}]", table, Variant)
        if "name" not in fields:
            raise LeaderboardConfigError(f"{path}: variants[{i}]: missing field 'name'")
        variant = Variant(**fields)
        if variant.mask not in MASKS:
            raise LeaderboardConfigError(f"{path}: variants[{i}].mask: expected one of {MASKS}, found {variant.mask!r}")
        variants.append(variant)
    _check_variants(path, variants)
    return tuple(variants)


def _check_variants(path: Path, variants: list[Variant]) -> None:
    names = [safe_name(v.name).lower() for v in variants]
    for i, variant in enumerate(variants):
        if names.index(names[i]) != i:
            raise LeaderboardConfigError(f"{path}: variants[{i}].name: {variant.name!r} repeats an earlier name")
        changed = variant.changes(variants[0])
        if i and len(changed) != 1:
            raise LeaderboardConfigError(
                f"{path}: variants[{i}] ({variant.name!r}): expected exactly one factor changed from the default "
                f"{variants[0].name!r} (one of {FACTORS}), found {changed or 'none'}"
            )


def _check_budget(path: Path, train: TrainBudget, score: Scoring) -> None:
    for where, value in (("train.steps", train.steps), ("train.batch_size", train.batch_size)):
        if value < 1:
            raise LeaderboardConfigError(f"{path}: {where}: expected at least 1, found {value}")
    for mode in score.modes:
        if mode not in ("pseudo", "closed-loop"):
            raise LeaderboardConfigError(f"{path}: score.modes: expected 'pseudo' or 'closed-loop', found {mode!r}")
    for k in (score.steps, *score.default_steps):
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise LeaderboardConfigError(f"{path}: score: denoising steps must be integers >= 1, found {k!r}")


def _parts(path: Path, data: dict[str, Any], quick: bool) -> tuple[TrainBudget, Scoring]:
    train = _table(path, "train", data.get("train", {}), TrainBudget)
    score = _table(path, "score", data.get("score", {}), Scoring)
    if quick:
        extra = expect_type(path, "quick", data.get("quick", {}), dict, "a table")
        reject_unknown(path, "quick", set(extra), {"train", "score"})
        train |= _table(path, "quick.train", extra.get("train", {}), TrainBudget)
        score |= _table(path, "quick.score", extra.get("score", {}), Scoring)
        train["cache_dir"] = None  # a quick run keeps its clips in its own out
    return TrainBudget(**train), Scoring(**score)


def _default_out(path: Path, data: dict[str, Any], quick: bool) -> Path:
    """The config's ``out`` (else ``runs/ablation/<stem>``), with ``-quick`` appended for a quick run."""
    out = expect_type(path, "out", data.get("out", f"runs/ablation/{path.stem}"), str, "a path string")
    return Path(out + "-quick" if quick else out)


def load_ablation(path: str | os.PathLike, *, quick: bool = False, out: str | os.PathLike | None = None) -> Ablation:
    """Read and check an ablation TOML file.

    Args:
        path: The TOML file.
        quick: Apply its ``[quick]`` overrides.
        out: Output directory replacing the config's ``out``.

    Raises:
        LeaderboardConfigError: Naming the file, the field, what was expected and what was found.
    """
    path = Path(path)
    data = read_toml(path)
    reject_unknown(path, "top level", set(data), _TOP)
    train, score = _parts(path, data, quick)
    _check_budget(path, train, score)
    name = expect_type(path, "name", data.get("name", path.stem), str, "a string")
    out_dir = Path(out) if out is not None else _default_out(path, data, quick)
    root = data.get("root")
    if root is not None:
        root = expect_type(path, "root", root, str, "a path string")
    note = expect_type(path, "note", data.get("note", ""), str, "a string")
    return Ablation(name, path, out_dir, root, train, score, _variants(path, data.get("variants")), quick, note)
