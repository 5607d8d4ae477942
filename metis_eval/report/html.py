"""Building blocks of the browsable reports: escaping, the page shell, tables, heatmaps, notes.

Every page is one self-contained file: CSS and JavaScript inline, images as data URIs, nothing
fetched from anywhere. Text that comes from data (scene ids, entry names, error messages) goes
through :func:`esc` (HTML-escaped, control characters written as escapes); JSON embedded in a
page goes through :func:`json_script`. Output depends on its inputs alone (no clock, no random
order), so the same run gives the same bytes.
"""

from __future__ import annotations

import dataclasses
import html
import itertools
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from metis_eval.report.assets import BASE_CSS, TABLE_JS
from metis_eval.text import printable

# What each column means, as README.md's Scoring tables say it (shown on every page).
ABBREVIATIONS: tuple[tuple[str, str], ...] = (
    ("EPDMS", "extended PDM score (NAVSIM v2): NC DAC DDC TLC (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16"),
    ("PDMS", "PDM score (NAVSIM v1): NC DAC (5 EP + 5 TTC + 2 C) / 12"),
    ("NC", "no at-fault collision (0.5 for a static object); multiplier"),
    ("DAC", "drivable area compliance: every box corner on the road at every step; multiplier"),
    ("DDC", "driving direction compliance: off-route distance over 1 s; multiplier"),
    ("TLC", "traffic light compliance: never touching a red on-route connector; multiplier"),
    ("EP", "ego progress along the route, relative to the PDM-Closed reference; weight 5"),
    ("TTC", "time to collision above 0.9 s at constant velocity; weight 5"),
    ("LK", "lane keeping: never 2 s over 0.5 m from the centreline outside junctions; weight 2"),
    ("HC", "history comfort: six comfort signals over the logged history plus the plan; weight 2"),
    ("EC", "extended comfort: consecutive plans agree; weight 2"),
    ("C", "v1 comfort over the plan alone (PDMS only); weight 2"),
    ("coverage", "scored scenes / scenes; a scene that did not score counts as 0 everywhere"),
    ("stage 1, stage 2", "mean stage EPDMS over the scored scenes"),
)

FOXGLOVE_NOTE = (
    "Each scene's .mcap opens in Foxglove or Lichtblick with no set-up: File > Open local file, "
    "add a 3D panel with display frame 'world' (or 'ego' to follow the car) and an Image panel on "
    "/camera; the JSON channels (/rollout/step, /rollout/result) show in a Raw Messages panel."
)

# viridis at five stops: the heatmaps and their colour bar share it (dark = low, yellow = high)
VIRIDIS = ((68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37))


def esc(value: Any) -> str:
    """HTML-escaped, printable text of ``value`` (quotes included, so it is safe in attributes too).

    Control characters are written as escapes first (:func:`metis_eval.text.printable`): a page's
    text never holds a raw terminal escape sequence, in a browser or under ``cat``.
    """
    return html.escape(printable(value), quote=True)


def json_script(element_id: str, data: Any) -> str:
    r"""``data`` as JSON in a ``<script type="application/json">`` element.

    ``<``, ``>`` and ``&`` are written as ``\u`` escapes: the text stays valid JSON and can never
    close the element or open a comment, whatever a scene id or error message holds.
    """
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    text = text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    return f'<script type="application/json" id="{esc(element_id)}">{text}</script>'


def page(title: str, body: str, *, css: str = "", scripts: Sequence[str] = (), body_class: str = "") -> str:
    """A whole HTML document: the base style, ``css``, ``body`` and the inline ``scripts``."""
    head = (
        '<meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{esc(title)}</title><style>{BASE_CSS}{css}</style>"
    )
    code = "".join(f"<script>{s}</script>" for s in (TABLE_JS, *scripts))
    klass = f' class="{esc(body_class)}"' if body_class else ""
    return f'<!doctype html><html lang="en"><head>{head}</head><body{klass}>{body}{code}</body></html>\n'


def pct(value: float | None) -> str:
    """A fraction as the tables print it (x 100, one decimal); '-' for a missing value."""
    if value is None or not math.isfinite(value):
        return "-"
    return f"{100 * value:.1f}"


def sort_key(value: float | None) -> str:
    """A cell's ``data-v`` for sorting: the number, or '' (sorted last) when there is none."""
    return "" if value is None or not math.isfinite(value) else f"{value:.6f}"


def heat_style(value: float | None) -> str:
    """Background and text colour of a heatmap cell holding a fraction (viridis, 0 to 1)."""
    if value is None or not math.isfinite(value):
        return "background:#f4f4f4;color:#777"
    x = min(max(value, 0.0), 1.0) * (len(VIRIDIS) - 1)
    low = min(int(x), len(VIRIDIS) - 2)
    frac = x - low
    rgb = [round(a + (b - a) * frac) for a, b in zip(VIRIDIS[low], VIRIDIS[low + 1], strict=True)]
    text = "#000" if x > 2.2 else "#fff"  # dark text on the light (green, yellow) end
    return f"background:rgb({rgb[0]},{rgb[1]},{rgb[2]});color:{text}"


def heat_cell(value: float | None, title: str = "") -> str:
    """A ``<td>`` coloured by ``value`` that also prints it (x 100)."""
    tip = f' title="{esc(title)}"' if title else ""
    return f'<td class="heat" style="{heat_style(value)}" data-v="{sort_key(value)}"{tip}>{pct(value)}</td>'


def colour_bar(label: str = "score x 100") -> str:
    """The heatmaps' colour bar: the gradient, its ticks and what it measures."""
    stops = ", ".join(f"rgb({r},{g},{b}) {100 * i / (len(VIRIDIS) - 1):.0f}%" for i, (r, g, b) in enumerate(VIRIDIS))
    ticks = "".join(f"<span>{v}</span>" for v in (0, 25, 50, 75, 100))
    return (
        f'<div class="colourbar" role="img" aria-label="colour bar: {esc(label)}, 0 to 100">'
        f'<div class="bar" style="background:linear-gradient(to right, {stops})"></div>'
        f'<div class="ticks">{ticks}</div><div class="caption">{esc(label)}: 0 worst, 100 best; '
        "grey: no value</div></div>"
    )


def table(
    headers: Sequence[str],
    rows: Iterable[str],
    *,
    table_id: str = "",
    klass: str = "sortable",
    titles: Mapping[str, str] | None = None,
    tall: bool = False,
) -> str:
    """A table whose header cells sort it when clicked (``rows`` are ready ``<tr>`` strings).

    The table sits in its own scroll box, so a table wider than the window scrolls sideways
    instead of being cut at the window's edge; a ``tall`` one (a long scene list) also scrolls
    down inside its box, which keeps its sticky header in sight. Every header has a tooltip: its
    meaning when ``titles`` knows it, else its full text (long names wrap at underscores).
    """
    titles = titles or {}
    ident = f' id="{esc(table_id)}"' if table_id else ""
    head = "".join(f'<th scope="col"{_title(titles.get(h) or h)}>{header_text(h)}</th>' for h in headers)
    grid = f'<table class="{esc(klass)}"{ident}><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>'
    return f'<div class="{"scroll tall" if tall else "scroll"}">{grid}</div>'


def header_text(name: str) -> str:
    """A header's escaped text with a break opportunity after each underscore.

    Scenario types such as ``hard_brake_ahead`` have no space to wrap at: without these breaks
    a narrow heatmap column cuts them.
    """
    return "_<wbr>".join(esc(part) for part in str(name).split("_"))


def _title(text: str) -> str:
    return f' title="{esc(text)}"' if text else ""


_TEXT = object()  # cell(): sort by the text itself


def cell(text: str, value: Any = _TEXT, *, klass: str = "", raw: bool = False) -> str:
    """A ``<td>``: its text (escaped unless ``raw``) and what it sorts by.

    Args:
        text: What the cell shows.
        value: A number (None: no value, sorted last) or a string to sort by; default: the text.
        klass: CSS class.
        raw: ``text`` is HTML already (its parts escaped by the caller).
    """
    if value is _TEXT:
        key = "" if raw else esc(text)
    elif value is None or isinstance(value, int | float):
        key = sort_key(value)
    else:
        key = esc(value)
    klass_attr = f' class="{esc(klass)}"' if klass else ""
    return f'<td{klass_attr} data-v="{key}">{text if raw else esc(text)}</td>'


def abbreviations(keys: Sequence[str] | None = None) -> str:
    """What each column means, as a definition list (``keys``: only those, in this order)."""
    chosen = ABBREVIATIONS if keys is None else [a for a in ABBREVIATIONS if a[0] in keys]
    items = "".join(f"<dt>{esc(k)}</dt><dd>{esc(v)}</dd>" for k, v in chosen)
    return (
        '<details class="abbr" open><summary>What the columns mean</summary>'
        f"<dl>{items}</dl><p>Values are x 100. Multipliers are 0 or 1 (NC and DDC also 0.5).</p></details>"
    )


def column_titles() -> dict[str, str]:
    """Header tooltips: each abbreviation's meaning (hovering a column header shows it)."""
    return {k: v for k, v in ABBREVIATIONS}


def foxglove_note() -> str:
    """The short note on opening recordings in Foxglove or Lichtblick."""
    return f'<p class="note">{esc(FOXGLOVE_NOTE)}</p>'


@dataclasses.dataclass(frozen=True)
class Filter:
    """One select box of a :func:`filter_bar`.

    Attributes:
        key: The row attribute it reads (``data-<key>``).
        label: Its label.
        choices: (value, text, group) per option; consecutive options of one non-empty group
            share an ``<optgroup>``.
        match: ``equal`` (the attribute is the value) or ``token`` (the attribute is a
            space-separated list holding the value, e.g. every sub-score a scene failed).
    """

    key: str
    label: str
    choices: Sequence[tuple[str, str, str]]
    match: str = "equal"


def filter_bar(target: str, filters: Sequence[Filter | tuple[str, str, Sequence[str]]], note: str = "") -> str:
    """Select boxes that hide the rows of table ``target`` that do not match every chosen value.

    Args:
        target: The table's id.
        filters: A :class:`Filter`, or (row attribute, label, choices) for an ``equal`` one.
        note: What the filters mean (shown under them, escaped).
    """
    boxes = []
    for item in filters:
        f = item if isinstance(item, Filter) else Filter(item[0], item[1], [(c, c, "") for c in item[2]])
        options = '<option value="">all</option>' + _options(f.choices)
        boxes.append(
            f'<label>{esc(f.label)} <select data-filter="{esc(f.key)}" data-match="{esc(f.match)}">{options}</select>'
            "</label>"
        )
    counter = '<span class="shown" aria-live="polite"></span>'
    text = f'<p class="muted filter-note">{esc(note)}</p>' if note else ""
    return f'<div class="filters" data-table="{esc(target)}">{"".join(boxes)}{counter}</div>{text}'


def _options(choices: Sequence[tuple[str, str, str]]) -> str:
    out = []
    for group, items in itertools.groupby(choices, key=lambda c: c[2]):
        options = "".join(f'<option value="{esc(v)}">{esc(t)}</option>' for v, t, _ in items)
        out.append(f'<optgroup label="{esc(group)}">{options}</optgroup>' if group else options)
    return "".join(out)


# Which sub-scores a scene failed, for the "failed sub-score" filters (said on every page that has one).
FAILED_NOTE = (
    "failed sub-score: a scene failed a sub-score when its value is below 100 (x 100). For the "
    "multipliers NC, DAC, DDC and TLC that is 0 or 0.5, which cuts the scene's score; for EP, TTC, LK, "
    "HC and EC any shortfall (EP below 100: less progress than the PDM-Closed reference). A scene that "
    "did not score fails every sub-score. The sub-scores are the table's (stage 1's)."
)


def failed(subscores: Mapping[str, Any], scored: bool, keys: Sequence[str]) -> list[str]:
    """The ``keys`` a scene failed (see :data:`FAILED_NOTE`); a scene that did not score fails all.

    A key the scene has no value for (e.g. a walk's numbers) is not a failure: there is nothing
    below 1 to see.
    """
    if not scored:
        return list(keys)
    values = {k: subscores.get(k) for k in keys}
    return [k for k, v in values.items() if isinstance(v, int | float) and math.isfinite(v) and v < 1.0 - 1e-9]


def heatmap(
    corner: str,
    columns: Sequence[str],
    rows: Sequence[tuple[str, Sequence[float | None]]],
    *,
    label: str = "score x 100",
    table_id: str = "",
) -> str:
    """A sortable table of coloured cells that print their values, then its labelled colour bar.

    Args:
        corner: The first column's header (what the rows are).
        columns: Column headers.
        rows: (row name, a fraction or None per column).
        label: What the colours measure (the colour bar's caption).
        table_id: The table's id.
    """
    body = []
    for name, values in rows:
        cells = "".join(heat_cell(v, f"{name}, {c}: {pct(v)}") for c, v in zip(columns, values, strict=True))
        body.append(f"<tr>{cell(name)}{cells}</tr>")
    grid = table([corner, *columns], body, table_id=table_id, klass="sortable heatmap", titles=column_titles())
    return grid + colour_bar(label)
