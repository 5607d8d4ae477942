"""Checkpoints: ``model.safetensors`` (every tensor) plus ``config.json`` (everything else).

``config.json`` holds the format tag, the model configuration, the normalisation statistics,
training metadata, the code version and the weights' sha256. Loading checks every value of the
model configuration against its declared type and range (:data:`agents.metis.config.LIMITS`),
verifies the digest, then compares the tensor names, shapes and dtypes of the safetensors header
with the model built on the meta device (strict) before allocating anything, and refuses any
weight that is NaN or infinite; it refuses pickle-based formats outright: a checkpoint can never
execute code. Saving writes to temporary files and renames, so an
interrupted save never leaves a half-written checkpoint behind.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import re
from pathlib import Path
from typing import Any

import safetensors.torch
import torch

from agents.metis.codec import CausalCodec
from agents.metis.config import MetisConfig
from agents.metis.device import resolve_device
from agents.metis.model import MetisModel
from agents.metis.normalization import NormStats
from agents.metis.policy import MetisPolicy
from agents.metis.text import BuiltinTextEncoder, T5TextEncoder

FORMAT = "metis-eval/checkpoint-v1"
WEIGHTS = "model.safetensors"
CONFIG = "config.json"
SAFETENSORS_DTYPES = {
    torch.int64: "I64",
    torch.int32: "I32",
    torch.int16: "I16",
    torch.int8: "I8",
    torch.uint8: "U8",
    torch.bool: "BOOL",
}
"""Header names of the non-floating dtypes a module could hold (none does today)."""
PICKLE_SUFFIXES = frozenset({".pt", ".pth", ".ckpt", ".pkl", ".pickle", ".bin", ".tar"})
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "default"
"""The shipped tiny checkpoint (``make checkpoint`` rebuilds it)."""
MAX_CONFIG_BYTES = 16 * 2**20
"""Largest ``config.json`` that is parsed (the shipped ones are about 5 kB)."""
SHA256 = re.compile(r"[0-9a-f]{64}")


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
    size = source.stat().st_size
    if size > MAX_CONFIG_BYTES:
        raise CheckpointError(f"{source}: expected a config of at most {MAX_CONFIG_BYTES} bytes, found {size}")
    try:
        document = json.loads(source.read_text())
    except (ValueError, RecursionError) as err:  # bad JSON, bad UTF-8, an over-long integer, deep nesting
        raise CheckpointError(f"{source}: expected JSON, found {type(err).__name__}: {err}") from err
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise CheckpointError(f"{source}: format: expected {FORMAT!r}, found {found!r}")
    _check_sections(document, source)
    return document


def _check_sections(document: dict[str, Any], source: Path) -> None:
    """The sections the loader reads are objects, and the weights' digest is a sha256.

    The values of ``model`` and ``normalization`` are checked where they are parsed
    (:meth:`MetisConfig.from_dict`, :meth:`NormStats.from_dict`); ``training`` is optional.

    Raises:
        CheckpointError: Naming ``source``, the field, what was expected and what was found.
    """
    for key in ("model", "normalization", "weights"):
        if not isinstance(document.get(key), dict):
            raise CheckpointError(f"{source}: {key}: expected an object, found {type(document.get(key)).__name__}")
    if not isinstance(document.get("training", {}), dict):
        raise CheckpointError(f"{source}: training: expected an object, found {type(document['training']).__name__}")
    digest = document["weights"].get("sha256")
    if not (isinstance(digest, str) and SHA256.fullmatch(digest)):
        shown = repr(digest) if len(repr(digest)) <= 70 else repr(digest)[:67] + "..."
        raise CheckpointError(f"{source}: weights.sha256: expected 64 lowercase hex digits, found {shown}")


def load_checkpoint(
    path: str | os.PathLike, *, t5_path: str | os.PathLike | None = None, device: str | torch.device = "cpu"
) -> MetisPolicy:
    """Load a checkpoint directory (or its ``config.json``) into an eval-mode :class:`MetisPolicy`.

    Every value of ``config.json``'s model is checked against its declared type and range first
    (:data:`agents.metis.config.LIMITS`), so no value can make the build hang or exhaust memory.
    The modules are then built on the meta device (shapes and dtypes, no storage) and compared
    with the safetensors header; real memory is allocated only once every name, shape and dtype
    matches, so a ``config.json`` that describes a far larger model than its weights fails before
    allocating it (in about 0.15 s, plus a one-time 0.9 s per process, see :func:`_meta_parts`).
    Finally every weight is checked finite, as loaded into the model's dtype.

    Args:
        path: The checkpoint directory.
        t5_path: Local T5 directory, for checkpoints trained with ``text_encoder = "t5"``.
        device: Where the MoT and the codec are allocated (``cpu``, ``cuda:1``, ``auto``, ... as
            :func:`agents.metis.device.resolve_device` reads it): the file is read into CPU memory
            and each tensor copied into its module's own allocation on the device (no second CPU
            copy of the weights). The text encoder stays on the CPU.

    Raises:
        ValueError: ``device`` is unknown or not available here (before the files are read).
        CheckpointError: Pickles, missing files, malformed JSON, a configuration value of the
            wrong type, out of its range or not fitting the others, a digest mismatch, tensors that
            do not match the configuration, or NaN or infinite weights; the message names the file
            and field (``config.json: model.depth``, with what was expected and what was found; for
            tensors: the weights file, the first offending tensors with the expected and the found
            shape or their count of NaN and inf values, and the missing and unexpected names).
    """
    target = resolve_device(device, option="load_checkpoint: device")
    directory = _resolve(path)
    document = read_config(directory)
    source = str(directory / CONFIG)
    try:
        config = MetisConfig.from_dict(document["model"], source=source)
        action_shape = (config.num_waypoints, config.action_channels)
        stats = NormStats.from_dict(document["normalization"], source, config.latent_channels, action_shape)
    except ValueError as err:
        raise CheckpointError(str(err)) from err
    weights = directory / WEIGHTS
    expected = document["weights"].get("sha256")
    found = sha256_file(weights)
    if found != expected:
        raise CheckpointError(f"{weights}: sha256: expected {expected}, found {found} (the file changed or is corrupt)")
    parts = _meta_parts(config)
    _check_header(parts, _read_header(weights), weights, source)
    text = parts["text"] if "text" in parts else _t5_encoder(t5_path, config, source)
    _materialise(parts, _load_tensors(weights), weights, target)
    policy = MetisPolicy(config, parts["mot"], parts["codec"], text, stats, document.get("training", {}), found)
    return policy.eval()


def _t5_encoder(t5_path: str | os.PathLike | None, config: MetisConfig, source: str) -> T5TextEncoder:
    if t5_path is None:
        raise CheckpointError(f"{source}: model.text_encoder is 't5': pass t5_path, a local T5 directory")
    return T5TextEncoder(t5_path, config.text_len)


def _meta_parts(config: MetisConfig) -> dict[str, torch.nn.Module]:
    """The modules whose tensors the weights file holds, keyed by tensor-name prefix, on the meta device.

    A T5 text encoder has its own weights directory, so only the built-in table is a part. The
    first meta build in a process costs about 0.9 s more than later ones: the constructors'
    ``randn``, scalar division and ``normal_`` have only Python meta kernels in torch 2.13, whose
    first call imports sympy and torch._dynamo.
    """
    with torch.device("meta"):
        parts = {"mot": MetisModel(config), "codec": CausalCodec(config)}
        if config.text_encoder == "builtin":
            parts["text"] = BuiltinTextEncoder(config)
    return parts


def _read_header(weights: Path) -> dict[str, tuple[tuple[int, ...], str]]:
    """Name -> (shape, safetensors dtype) of every tensor in ``weights``, from the header alone."""
    try:
        with safetensors.safe_open(str(weights), framework="pt") as f:
            slices = {name: f.get_slice(name) for name in f.keys()}  # noqa: SIM118 (safe_open is no dict)
            return {name: (tuple(s.get_shape()), s.get_dtype()) for name, s in slices.items()}
    except Exception as err:  # SafetensorError is not a ValueError; name the file either way
        raise CheckpointError(f"{weights}: not a valid safetensors file ({type(err).__name__}: {err})") from None


def _load_tensors(weights: Path) -> dict[str, torch.Tensor]:
    try:
        return safetensors.torch.load_file(str(weights))
    except Exception as err:  # SafetensorError is not a ValueError; name the file either way
        raise CheckpointError(f"{weights}: not a valid safetensors file ({type(err).__name__}: {err})") from None


def _check_header(
    parts: dict[str, torch.nn.Module], header: dict[str, tuple[tuple[int, ...], str]], weights: Path, source: str
) -> None:
    """Compare the meta modules' tensors with the file's header, all problems in one message.

    Raises:
        CheckpointError: Naming ``weights``, the first tensors of the wrong shape or dtype (expected
            and found), and the first missing and unexpected names, each with its count.
    """
    expected = {f"{prefix}.{k}": v for prefix, module in parts.items() for k, v in module.state_dict().items()}
    common = [name for name in expected if name in header]  # in module order: the first offenders come first
    shapes = [
        f"{name}: expected shape {tuple(expected[name].shape)}, found {header[name][0]}"
        for name in common
        if tuple(expected[name].shape) != header[name][0]
    ]
    dtypes = [
        f"{name}: expected dtype {expected[name].dtype} (or another floating-point type), found {header[name][1]}"
        for name in common
        if not _castable(header[name][1], expected[name].dtype)
    ]
    problems = _first(shapes, 3, "of the wrong shape") + _first(dtypes, 3, "of a wrong dtype")
    missing = [name for name in expected if name not in header]
    unexpected = sorted(set(header) - set(expected))
    if missing:
        problems.append(f"missing tensors {_names(missing)}")
    if unexpected:
        prefixes = {name.split(".", 1)[0] for name in unexpected} - set(parts)
        hint = f" (expected prefixes {sorted(parts)})" if prefixes else ""
        problems.append(f"unexpected tensors {_names(unexpected)}{hint}")
    if problems:
        raise CheckpointError(f"{weights}: tensors do not match the model in {source}: " + "; ".join(problems))


def _castable(found: str, expected: torch.dtype) -> bool:
    """Whether a safetensors dtype loads into a parameter of dtype ``expected``.

    Loading copies into the module's own tensors, so any floating-point file dtype (a bfloat16
    export, say) is converted as ``Tensor.copy_`` converts it; an integer or boolean tensor in
    place of a floating-point parameter means the file holds something else.
    """
    if expected.is_floating_point:
        return found.startswith(("F", "BF"))
    return found == SAFETENSORS_DTYPES.get(expected)


def _first(items: list[str], limit: int, what: str) -> list[str]:
    more = [f"(and {len(items) - limit} more {what})"] if len(items) > limit else []
    return items[:limit] + more


def _names(names: list[str], limit: int = 5) -> str:
    more = f" (and {len(names) - limit} more)" if len(names) > limit else ""
    return f"{names[:limit]}{more}"


def _materialise(
    parts: dict[str, torch.nn.Module], tensors: dict[str, torch.Tensor], weights: Path, device: torch.device
) -> None:
    """Replace the checked meta modules' tensors with real ones holding ``tensors``, on ``device``.

    Each tensor is a fresh allocation of the module's own shape and dtype, filled by ``copy_``
    (which converts a bfloat16 or float64 export as loading into a CPU-built module did), then
    assigned in place of the meta one: the same values, dtype and layout as building on the CPU
    and loading into it, without the random initialisation that the copy would overwrite.
    ``Module.to_empty`` would do the same, but its first call in a process imports sympy (0.8 s).
    The built-in text table stays on the CPU whatever ``device`` is (see ``MetisPolicy.to``).

    Raises:
        CheckpointError: A tensor holds NaN or infinite values (checked after the conversion, so a
            float64 value too large for float32 is one too); nothing is assigned then.
    """
    states = {}
    for prefix, module in parts.items():
        where = torch.device("cpu") if prefix == "text" else device
        unsaved = _unsaved(module)
        if unsaved:  # they would stay on the meta device, and no file fills them
            raise RuntimeError(f"{prefix}: tensors outside the state_dict {unsaved} cannot be loaded from {weights}")
        states[prefix] = {
            name: _filled(meta, tensors, f"{prefix}.{name}", weights, where)
            for name, meta in module.state_dict().items()
        }
    _check_finite(states, weights)
    for prefix, module in parts.items():
        module.load_state_dict(states[prefix], strict=True, assign=True)


def _check_finite(states: dict[str, dict[str, torch.Tensor]], weights: Path) -> None:
    """Refuse weights with NaN or infinite values, naming the first such tensors and their counts.

    Raises:
        CheckpointError: Naming ``weights`` and each offending tensor (the first 3, then a count).
    """
    bad = [
        f"{prefix}.{name} ({int(value.isnan().sum())} NaN and {int(value.isinf().sum())} inf of {value.numel()})"
        for prefix, state in states.items()
        for name, value in state.items()
        if value.is_floating_point() and not bool(value.isfinite().all())
    ]
    if bad:
        listed = _first(bad, 3, "tensors with NaN or inf values")
        raise CheckpointError(f"{weights}: expected finite weights, found NaN or inf values in " + ", ".join(listed))


def _filled(
    meta: torch.Tensor, tensors: dict[str, torch.Tensor], name: str, weights: Path, device: torch.device
) -> torch.Tensor:
    value = tensors.get(name)
    if value is None or value.shape != meta.shape:  # only if the file changed after its header was read
        found = None if value is None else tuple(value.shape)
        raise CheckpointError(
            f"{weights}: {name}: expected shape {tuple(meta.shape)}, found {found} (the file changed)"
        )
    return torch.empty(meta.shape, dtype=meta.dtype, device=device).copy_(value)


def _unsaved(module: torch.nn.Module) -> list[str]:
    """Parameters and buffers that ``state_dict`` leaves out (non-persistent buffers)."""
    saved = set(module.state_dict())
    every = [name for name, _ in module.named_parameters()] + [name for name, _ in module.named_buffers()]
    return sorted(set(every) - saved)
