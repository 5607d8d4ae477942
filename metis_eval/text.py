r"""Text from data, made safe to print: no control character ever reaches a terminal or a report.

An agent's error message, an agent's name or a recorded field is data, and data may hold raw
escape sequences (``ESC ] 0 ; title BEL`` retitles a terminal, ``ESC [ 31 m`` recolours it, a
carriage return overwrites the line before it). :func:`printable` writes every such character
as a Python-style escape (``\x1b``), so what is printed is exactly what the data held, one
visible character at a time. Everything else is kept as it is: letters and symbols of any
script, and ``[``/``]`` (the CLI prints data verbatim, never as rich markup).

Imports nothing from the project, so the CLI, the report writers and the leaderboard can all
import it without a cycle.
"""

from __future__ import annotations

import unicodedata
from typing import Any

# Not in Unicode's Cc category but as able to rearrange or break a line on a terminal or a page:
# the line and paragraph separators and the bidirectional embeddings, overrides and isolates.
_FORMATTING = frozenset("\u2028\u2029\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")


def _escaped(char: str) -> str:
    r"""``char`` as an escape: ``\xNN`` up to U+00FF, ``\uNNNN`` above it."""
    code = ord(char)
    return f"\\x{code:02x}" if code <= 0xFF else f"\\u{code:04x}"


def _is_control(char: str) -> bool:
    """True for C0 and C1 control characters, DEL, and the characters in ``_FORMATTING``."""
    return unicodedata.category(char) == "Cc" or char in _FORMATTING


def printable(value: object) -> str:
    r"""``str(value)`` with every control character written as an escape.

    C0 (U+0000 to U+001F, newline and tab included), DEL, C1 (U+0080 to U+009F) and the line
    separators and bidirectional controls become ``\x1b``-style escapes; all other text,
    brackets and backslashes included, is kept as it is.

    Args:
        value: Any value; its ``str`` is what is made printable.

    Returns:
        The text, with no control character left in it.
    """
    text = str(value)
    if text.isprintable():  # the common case: nothing to do (isprintable is False for every control)
        return text
    return "".join(_escaped(c) if _is_control(c) else c for c in text)


def printable_lines(text: str) -> str:
    r"""``text`` made :func:`printable` line by line, its ``\n`` line breaks kept.

    For a whole document built from data (a markdown report): every control character but the
    line breaks the document is made of is written as an escape.
    """
    return "\n".join(printable(line) for line in text.split("\n"))


def printable_data(value: Any) -> Any:
    """``value`` with every string in it, at any depth of dicts, lists and tuples, made :func:`printable`.

    For a command that prints a whole summary read from a file (``replay``): each field it
    prints is then safe, whichever it is. Keys are kept; other values are returned as they are.
    """
    if isinstance(value, str):
        return printable(value)
    if isinstance(value, dict):
        return {key: printable_data(item) for key, item in value.items()}
    if isinstance(value, list):
        return [printable_data(item) for item in value]
    if isinstance(value, tuple):
        return tuple(printable_data(item) for item in value)
    return value
