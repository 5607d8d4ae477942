"""File-name-safe names (imports nothing heavy: the CLI uses it before the harness is imported)."""

from __future__ import annotations

import re

_SAFE = re.compile(r"[^A-Za-z0-9._-]")


def safe_name(name: str) -> str:
    """A file-name-safe version of a name: no separators, no leading dots, at most 120 chars."""
    cleaned = _SAFE.sub("_", name).lstrip(".") or "_"
    return cleaned[:120]
