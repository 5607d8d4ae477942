"""Input checks at the boundaries: every failure names the field, the expectation and the finding."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class ValidationError(ValueError):
    """A value does not match the data model.

    Attributes:
        field: Dotted name of the offending field, e.g. ``Tracks.x``.
        expected: What the model requires.
        found: What was found instead.
    """

    def __init__(self, field: str, expected: str, found: str) -> None:
        super().__init__(f"{field}: expected {expected}, found {found}")
        self.field = field
        self.expected = expected
        self.found = found


def describe(value: object) -> str:
    """Short description of a value for error messages (dtype and shape for arrays)."""
    if isinstance(value, np.ndarray):
        return f"{value.dtype} array of shape {value.shape}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check_array(
    field: str,
    value: object,
    dtype: np.dtype | type,
    shape: Sequence[int | None],
    *,
    finite: bool = True,
) -> None:
    """Check an array's type, dtype, shape and (for floats) finiteness.

    Args:
        field: Dotted field name used in the error.
        value: The value to check.
        dtype: The exact dtype required.
        shape: Required shape; ``None`` entries accept any size.
        finite: Whether NaN and inf are rejected (float arrays only).

    Raises:
        ValidationError: On the first mismatch.
    """
    dtype = np.dtype(dtype)
    if (
        not isinstance(value, np.ndarray)
        or value.dtype != dtype
        or value.ndim != len(shape)
        or any(want is not None and got != want for got, want in zip(value.shape, shape, strict=True))
    ):
        # The message is built only here: reading a scene checks some 250 arrays.
        raise ValidationError(field, f"{dtype} array of shape {_shape_text(shape)}", describe(value))
    if finite and dtype.kind == "f" and not np.all(np.isfinite(value)):
        bad = np.argwhere(~np.isfinite(value))[0]
        raise ValidationError(field, "finite values", f"{value[tuple(bad)]} at index {tuple(int(i) for i in bad)}")


def check_type(field: str, value: object, kind: type | tuple[type, ...]) -> None:
    """Check that ``value`` is an instance of ``kind`` (bools are not accepted as numbers)."""
    if not isinstance(value, kind) or (
        isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,))
    ):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise ValidationError(field, names, describe(value))


def check_finite_number(field: str, value: object, *, minimum: float | None = None) -> None:
    """Check a finite real number, optionally bounded below (inclusive)."""
    check_type(field, value, (int, float))
    if not np.isfinite(value):
        raise ValidationError(field, "a finite number", describe(value))
    if minimum is not None and value < minimum:
        raise ValidationError(field, f"a number >= {minimum}", describe(value))


def check_enum_values(field: str, values: np.ndarray, allowed: Sequence[int]) -> None:
    """Check that every entry of an integer array is one of ``allowed``."""
    bad = ~np.isin(values, np.asarray(allowed))
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValidationError(field, f"values in {sorted(allowed)}", f"{values[index]} at {index}")


def _shape_text(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
