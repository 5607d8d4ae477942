"""Plain-text tables for the list commands (``scenarios list``, ``agents list`` and ``show``).

Aligned columns two spaces apart, the last one unpadded, one row per line and nothing drawn
around them: what ``kubectl get`` or ``docker ps`` print, so ``grep`` and ``awk`` read them,
and they print without rich, whose import and layout are most of a list command's time (the
commands must answer at once; ``--format json`` is the machine-readable form). Cells are data
(names, paths, help text), printed as they are: nothing is parsed as markup.
"""

from __future__ import annotations

from collections.abc import Sequence

from metis_eval.text import printable


def columns(header: Sequence[str], rows: Sequence[Sequence[object]], title: str = "") -> str:
    """``rows`` under ``header`` as aligned text, ``title`` above.

    A cell's line breaks become spaces and its other control characters escapes
    (:func:`metis_eval.text.printable`), so no cell can move the cursor or restyle the terminal.
    """
    cells = [[printable(" ".join(str(c).split("\n"))) for c in row] for row in [header, *rows]]
    widths = [max(len(row[k]) for row in cells) for k in range(len(header))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)).rstrip() for row in cells]
    return "\n".join([printable(title), *lines] if title else lines)
