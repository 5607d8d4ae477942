"""``compare.html``: one scene of a leaderboard, two entries side by side, on one time slider.

Each side is the entry's own scene page in an iframe (nothing is copied: the page stays small).
The pages report their time keys to this page, which merges them and sends both the same
``seek`` on every tick, so both rollouts show the same scene time. A URL such as
``compare.html#cell=0&scene=3&a=0&b=2`` opens a given pair.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from metis_eval.report.assets import COMPARE_CSS, COMPARE_JS
from metis_eval.report.extract import PSEUDO_EVERY
from metis_eval.report.html import esc, foxglove_note, json_script, page
from scenarios.types import SIM_DT

COMPARE_NAME = "compare.html"


def compare_html(title: str, cells: list[dict[str, Any]]) -> str:
    """The page.

    Args:
        title: The leaderboard's name.
        cells: Per suite and mode: ``label``, ``mode``, ``entries`` (names), ``scenes`` (each
            ``id``, ``type``, ``pages``: per entry the scene page's path relative to this page or
            None, ``scores``: per entry a short text).
    """
    data = {"cells": cells, "dt": {"pseudo": PSEUDO_EVERY * SIM_DT, "closed-loop": SIM_DT}}
    speeds = "".join(
        f'<option value="{v}"{" selected" if v == "1" else ""}>{v}x</option>' for v in ("0.25", "0.5", "1", "2", "4")
    )
    body = (
        f'<p><a href="leaderboard.html">&larr; leaderboard</a></p><h1>{esc(title)}: two entries, one scene</h1>'
        '<div class="pick">'
        '<label>suite and mode <select id="pick-cell"></select></label>'
        '<label>scene <select id="pick-scene"></select></label>'
        '<label>left <select id="pick-a"></select></label>'
        '<label>right <select id="pick-b"></select></label></div>'
        '<div class="controls"><button id="play" type="button">Play</button>'
        '<input type="range" id="slider" min="0" max="0" value="0" step="1" aria-label="time">'
        f'<span id="time"></span><label>speed <select id="speed">{speeds}</select></label></div>'
        '<div class="pair"><div><h3 id="left-title"></h3><iframe id="left" title="left entry"></iframe></div>'
        '<div><h3 id="right-title"></h3><iframe id="right" title="right entry"></iframe></div></div>'
        '<p class="note">Both sides follow the shared slider; each page\'s own controls work too (drag to pan, '
        "wheel to zoom). Pseudo-mode pages show each scored frame's plan as tracked, every 0.5 s.</p>"
        + foxglove_note()
        + json_script("compare-data", data)
    )
    return page(f"{title}: compare", body, css=COMPARE_CSS, scripts=[COMPARE_JS])


def write_compare_page(out: Path, title: str, cells: list[dict[str, Any]]) -> Path:
    """Write ``compare.html`` into ``out`` (see :func:`compare_html`)."""
    path = Path(out) / COMPARE_NAME
    path.write_text(compare_html(title, cells), encoding="utf-8")
    return path
