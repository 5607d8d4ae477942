"""Checkpoints: ``model.safetensors`` (every tensor) plus ``config.json`` (everything else).

``config.json`` holds the format tag, the model configuration, the normalisation statistics,
training metadata, the code version and the weights' sha256. Loading verifies the digest and
the tensor names and shapes (strict), and refuses pickle-based formats outright: a checkpoint
can never execute code. Saving writes to temporary files and renames, so an interrupted save
never leaves a half-written checkpoint behind.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
from pathlib import Path
from typing import Any

import safetensors.torch
import torch

from agents.metis.codec import CausalCodec
from agents.metis.config import MetisConfig
from agents.metis.model import MetisModel
from agents.metis.normalization import NormStats
from agents.metis.policy import MetisPolicy
from agents.metis.text import BuiltinTextEncoder, T5TextEncoder

FORMAT = "metis-eval/checkpoint-v1"
WEIGHTS = "model.safetensors"
CONFIG = "config.json"
PICKLE_SUFFIXES = frozenset({".pt", ".pth", ".ckpt", ".pkl", ".pickle", ".bin", ".tar"})
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "default"
"""The shipped tiny checkpoint (``make checkpoint`` rebuilds it)."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded: names the file and the problem."""


def code_version() -> str:
    """The installed metis-eval version."""
    try:
        return importlib.metadata.version("metis-eval")
    except importlib.metadata.PackageNotFoundError:
        return "0.0.0+source"


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _tensors(policy: MetisPolicy) -> dict[str, torch.Tensor]:
    tensors = {f"mot.{k}": v for k, v in policy.model.state_dict().items()}
    tensors |= {f"codec.{k}": v for k, v in policy.codec.state_dict().items()}
    if isinstance(policy.text, BuiltinTextEncoder):
        tensors |= {f"text.{k}": v for k, v in policy.text.state_dict().items()}
    return {k: v.detach().contiguous() for k, v in tensors.items()}


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    write(tmp)
    os.chmod(tmp, 0o644)  # safetensors creates files private to the user; checkpoints are meant to be shared
    os.replace(tmp, path)


def save_checkpoint(policy: MetisPolicy, directory: str | os.PathLike, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``policy`` to ``directory`` (created if needed); returns the directory."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    weights = directory / WEIGHTS
    tensors = _tensors(policy)
    _write_atomic(weights, lambda p: safetensors.torch.save_file(tensors, str(p), metadata={"format": FORMAT}))
    document = {
        "format": FORMAT,
        "code_version": code_version(),
        "model": policy.config.to_dict(),
        "normalization": policy.stats.to_dict(),
        "training": metadata if metadata is not None else policy.metadata,
        "weights": {"file": WEIGHTS, "sha256": sha256_file(weights), "num_tensors": len(tensors)},
    }
    text = json.dumps(document, indent=2, sort_keys=True) + "\n"
    _write_atomic(directory / CONFIG, lambda p: p.write_text(text))
    return directory


def _resolve(path: str | os.PathLike) -> Path:
    path = Path(path)
    if path.suffix.lower() in PICKLE_SUFFIXES:
        raise CheckpointError(
            f"{path}: refusing a pickle-based checkpoint ({path.suffix}); metis-eval loads only "
            f"safetensors weights with a JSON config, which cannot execute code"
        )
    if path.is_file() and path.name in (CONFIG, WEIGHTS):
        path = path.parent
    if not path.is_dir():
        raise CheckpointError(f"{path}: expected a checkpoint directory with {CONFIG} and {WEIGHTS}, found nothing")
    for name in (CONFIG, WEIGHTS):
        if not (path / name).is_file():
            raise CheckpointError(f"{path}: expected {name} in the checkpoint directory, found it missing")
    return path


def read_config(path: str | os.PathLike) -> dict[str, Any]:
    """The parsed and checked ``config.json`` of a checkpoint directory."""
    directory = _resolve(path)
    source = directory / CONFIG
    try:
        document = json.loads(source.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{source}: expected JSON, found {err}") from err
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise CheckpointError(f"{source}: format: expected {FORMAT!r}, found {found!r}")
    for key in ("model", "normalization", "weights"):
        if not isinstance(document.get(key), dict):
            raise CheckpointError(f"{source}: {key}: expected an object, found {type(document.get(key)).__name__}")
    return document


def load_checkpoint(path: str | os.PathLike, *, t5_path: str | os.PathLike | None = None) -> MetisPolicy:
    """Load a checkpoint directory (or its ``config.json``) into an eval-mode :class:`MetisPolicy`.

    Args:
        path: The checkpoint directory.
        t5_path: Local T5 directory, for checkpoints trained with ``text_encoder = "t5"``.

    Raises:
        CheckpointError: Pickles, missing files, malformed JSON, a digest mismatch, or tensors that
            do not match the configuration; the message names the file and field.
    """
    directory = _resolve(path)
    document = read_config(directory)
    source = str(directory / CONFIG)
    try:
        config = MetisConfig.from_dict(document["model"], source=f"{source}: model")
        stats = NormStats.from_dict(document["normalization"], source, config.latent_channels)
    except ValueError as err:
        raise CheckpointError(str(err)) from err
    weights = directory / WEIGHTS
    expected = document["weights"].get("sha256")
    found = sha256_file(weights)
    if found != expected:
        raise CheckpointError(f"{weights}: sha256: expected {expected}, found {found} (the file changed or is corrupt)")
    try:
        tensors = safetensors.torch.load_file(str(weights))
    except Exception as err:  # SafetensorError is not a ValueError; name the file either way
        raise CheckpointError(f"{weights}: not a valid safetensors file ({type(err).__name__}: {err})") from None
    policy = MetisPolicy(
        config, MetisModel(config), CausalCodec(config), None, stats, document.get("training", {}), found
    )
    policy.text = _text_encoder(config, t5_path, source)
    _load_state(policy, tensors, weights)
    return policy.eval()


def _text_encoder(config: MetisConfig, t5_path, source: str):
    if config.text_encoder == "builtin":
        return BuiltinTextEncoder(config)
    if t5_path is None:
        raise CheckpointError(f"{source}: model.text_encoder is 't5': pass t5_path, a local T5 directory")
    return T5TextEncoder(t5_path, config.text_len)


def _load_state(policy: MetisPolicy, tensors: dict[str, torch.Tensor], weights: Path) -> None:
    parts = {"mot": policy.model, "codec": policy.codec}
    if isinstance(policy.text, BuiltinTextEncoder):
        parts["text"] = policy.text
    unknown = sorted({k.split(".", 1)[0] for k in tensors} - set(parts))
    if unknown:
        raise CheckpointError(f"{weights}: tensors: expected prefixes {sorted(parts)}, found also {unknown}")
    for prefix, module in parts.items():
        state = {k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")}
        own = module.state_dict()
        missing, extra = sorted(set(own) - set(state)), sorted(set(state) - set(own))
        if missing or extra:
            raise CheckpointError(f"{weights}: {prefix}: missing tensors {missing[:5]}, unexpected {extra[:5]}")
        for name, value in state.items():
            if value.shape != own[name].shape:
                raise CheckpointError(
                    f"{weights}: {prefix}.{name}: expected shape {tuple(own[name].shape)}, found {tuple(value.shape)}"
                )
        module.load_state_dict(state, strict=True)
