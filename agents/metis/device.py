"""Where Metis runs and at what precision: ``device`` and ``dtype`` options resolved in one place.

The agent and training share these three functions, so ``auto`` means the same everywhere and an
unavailable device is refused with the same message, before any model is built::

    device = resolve_device("auto")          # cuda if available, else mps, else cpu
    dtype = resolve_dtype("auto", device)    # bfloat16 on a CUDA GPU that has it, else float32
    with autocast(device, dtype):
        ...                                  # float32 parameters; matmuls and convs in ``dtype``

Precision is autocast, never a cast of the weights: parameters, optimiser state and the flow's
Euler updates stay float32 (an update ``x + ds * v`` of a float32 ``x`` by a bfloat16 ``v`` is
float32), and only the operations autocast lists (linear layers, convolutions, attention) run in
the lower precision. ``float32`` means no autocast at all, so it is the very arithmetic of code
that never heard of this module.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator

import torch

DEVICE_KINDS = ("cpu", "cuda", "mps")
"""Device types Metis runs on (with ``auto``)."""
DTYPES: dict[str, torch.dtype] = {
    "float32": torch.float32,
    "fp32": torch.float32,
    "bfloat16": torch.bfloat16,
    "bf16": torch.bfloat16,
    "float16": torch.float16,
    "fp16": torch.float16,
}
"""Accepted ``dtype`` spellings (with ``auto``)."""


def available_devices() -> list[str]:
    """What this torch build on this machine can run on, e.g. ``["cpu"]`` or ``["cpu", "cuda:0", "cuda:1"]``."""
    found = ["cpu"]
    if torch.backends.cuda.is_built() and torch.cuda.is_available():
        found += [f"cuda:{i}" for i in range(torch.cuda.device_count())]
    if torch.backends.mps.is_built() and torch.backends.mps.is_available():
        found.append("mps")
    return found


def resolve_device(
    spec: str | torch.device = "auto", *, option: str = "device", kinds: tuple[str, ...] = DEVICE_KINDS
) -> torch.device:
    """The torch device a ``device`` option names, checked to exist here.

    Args:
        spec: ``auto`` (CUDA if available, else MPS, else CPU), ``cpu``, ``cuda``, ``cuda:N`` or
            ``mps`` (case and surrounding spaces ignored), or a ``torch.device``.
        option: How the caller names the option in messages (``metis: device``, ``--device``).
        kinds: The device types the caller can run on (a subset of :data:`DEVICE_KINDS`):
            ``auto`` picks among them only, and any other type is refused.

    Returns:
        The device; ``cuda`` without an index stays index-less (torch's current GPU).

    Raises:
        ValueError: One message naming ``option``, what was asked and what this torch build and
            machine have: an unknown spelling, a device type Metis does not run on, CUDA or MPS
            missing from the build or the machine, or a GPU index past the last GPU.
    """
    text = str(spec).strip().lower()
    if text == "auto":
        if "cuda" in kinds and torch.backends.cuda.is_built() and torch.cuda.is_available():
            return torch.device("cuda")
        if "mps" in kinds and torch.backends.mps.is_built() and torch.backends.mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    try:
        device = torch.device(text)
    except (RuntimeError, ValueError):  # torch's own message lists twenty device types: say ours
        device = None
    if device is None or device.type not in kinds:
        spelled = ["auto", *[k for k in ("cpu", "cuda", "cuda:N", "mps") if k.split(":")[0] in kinds]]
        raise ValueError(f"{option}: expected {', '.join(spelled[:-1])} or {spelled[-1]}, found {str(spec)!r}")
    problem = _unavailable(device)
    if problem:
        raise ValueError(f"{option}: cannot use {text!r}: {problem}; available here: {', '.join(available_devices())}")
    return device


def _unavailable(device: torch.device) -> str | None:
    """Why ``device`` cannot be used on this machine with this torch build, or None if it can."""
    build = f"this torch build ({torch.__version__})"
    if device.type == "cuda":
        if not torch.backends.cuda.is_built():
            return f"{build} has no CUDA support (a CPU-only build)"
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            return f"{build} supports CUDA but sees no GPU (torch.cuda.is_available() is False)"
        if device.index is not None and device.index >= count:
            return f"this machine has {count} GPU{'s' if count != 1 else ''} (cuda:0 to cuda:{count - 1})"
    if device.type == "mps":
        if not torch.backends.mps.is_built():
            return f"{build} has no MPS support (MPS is Apple silicon under macOS)"
        if not torch.backends.mps.is_available():
            return "MPS is built in but unavailable on this machine (it needs macOS 12.3+ on Apple silicon)"
        if device.index not in (None, 0):
            return "MPS has a single device, mps:0"
    return None


def resolve_dtype(spec: str | torch.dtype, device: torch.device, *, option: str = "dtype") -> torch.dtype:
    """The compute precision a ``dtype`` option names, for ``device``.

    Args:
        spec: ``auto`` (bfloat16 on a CUDA GPU that supports it, float32 otherwise: on the CPU,
            MPS, and older GPUs), ``float32``, ``bfloat16`` or ``float16`` (``fp32``, ``bf16``,
            ``fp16`` too), or a ``torch.dtype`` of those.
        device: Where it will run (from :func:`resolve_device`).
        option: How the caller names the option in messages.

    Returns:
        ``torch.float32`` (no autocast), ``torch.bfloat16`` or ``torch.float16`` (autocast).

    Raises:
        ValueError: An unknown spelling, or a precision autocast does not offer on ``device``'s type.
    """
    if isinstance(spec, torch.dtype):
        dtype = spec if spec in DTYPES.values() else None
    elif str(spec).strip().lower() == "auto":
        dtype = _auto_dtype(device)
    else:
        dtype = DTYPES.get(str(spec).strip().lower())
    if dtype is None:
        raise ValueError(f"{option}: expected auto, float32, bfloat16 or float16, found {str(spec)!r}")
    if dtype != torch.float32:
        _check_autocast(device, dtype, option)
    return dtype


def _auto_dtype(device: torch.device) -> torch.dtype:
    # bfloat16 keeps float32's exponent range (no loss scaling, no overflow in the flow's
    # velocities); GPUs before Ampere only emulate it, slower than float32, so they stay float32.
    if device.type == "cuda" and torch.cuda.is_bf16_supported(including_emulation=False):
        return torch.bfloat16
    return torch.float32


def _check_autocast(device: torch.device, dtype: torch.dtype, option: str) -> None:
    """Refuse a precision that ``torch.autocast`` would silently turn off on ``device``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # torch warns and disables autocast instead of raising
        try:
            context = torch.autocast(device.type, dtype=dtype)
        except RuntimeError as err:
            raise ValueError(f"{option}: {_name(dtype)} is not available on {device}: {err}") from None
    if caught or context.fast_dtype != dtype or not getattr(context, "_enabled", True):
        said = "; ".join(str(w.message).splitlines()[0] for w in caught) or "autocast disabled"
        raise ValueError(f"{option}: {_name(dtype)} is not available on {device} ({said})")


def _name(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


@contextlib.contextmanager
def autocast(device: torch.device, dtype: torch.dtype) -> Iterator[None]:
    """Run the enclosed code at ``dtype`` on ``device``: ``torch.autocast``, or nothing for float32.

    float32 enters no autocast context at all (not even a disabled one), so float32 code is the
    same sequence of kernels as before this option existed: the CPU plans stay bit-identical.
    """
    if dtype == torch.float32:
        yield
        return
    with torch.autocast(device.type, dtype=dtype):
        yield
