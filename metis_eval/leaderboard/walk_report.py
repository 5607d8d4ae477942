"""A walking leaderboard's tables: CityWalker's per category (open loop) and the walking rates (closed loop).

The driving report (:mod:`metis_eval.leaderboard.report`) writes the files and the page; for a
group of walking cells it asks this module for the group's markdown, CSV rows and HTML table.
Open-loop values are CityWalker's units (L2 in metres, MAOE in degrees, as the paper prints
them); closed-loop rates are per cent of scenes (a walk that did not score arrives nowhere and
is safe nowhere). An empty category is ``None`` in the JSON and CSV and a dash in the tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from metis_eval.report import html as rh
from metis_eval.report.compare import COMPARE_NAME
from metis_eval.report.walk_report import EVENTS, summary_table
from metis_eval.text import printable
from metis_eval.walking.run import PAPER_COLUMNS, citywalk_markdown, closed_markdown
from metis_eval.walking.summary import RATES, citywalk_table

NOTES = (
    "Walking, open loop: CityWalker's protocol (every sample of every walk, 5 waypoints 1 s apart); L2 in metres "
    "and MAOE in degrees per category, pooled over samples (a sample is in every category it matches; Mean "
    "averages the categories, All pools every sample). A walk whose agent failed counts as standing still at "
    "each of its samples. Closed loop: per cent of walks (a walk that did not score arrives nowhere and has "
    "every event); final distance is the mean over walks that scored, in metres."
)


def heading(suite: str, rows: Sequence[dict[str, Any]]) -> str:
    """A walking group's title: the suite, the mode and its number of walks."""
    return f"{suite}, walking {rows[0]['mode'].replace('-', ' ')} ({rows[0]['summary']['num_scenes']} walks)"


def markdown_group(suite: str, rows: Sequence[dict[str, Any]]) -> list[str]:
    """The group's markdown section (heading and table)."""
    if rows[0]["mode"] == "open-loop":
        scored = [(c["entry"], c["summary"]["citywalk"]) for c in rows]
        if any(table is None for _, table in scored):  # a cell none of whose walks could be read
            empty = ", ".join(name for name, table in scored if table is None)
            scored = [(n, t) for n, t in scored if t is not None]
            body = citywalk_markdown([(n, citywalk_table(t)) for n, t in scored]) if scored else ""
            body += f"\nno sample walked: {empty}\n"
        else:
            body = citywalk_markdown([(n, citywalk_table(t)) for n, t in scored])
    else:
        body = closed_markdown([(c["entry"], c["summary"]["rates"]) for c in rows])
    return [f"## {heading(suite, rows)}", "", body]


CSV_HEADER = (
    "entry",
    "agent",
    "suite",
    "mode",
    "num_scenes",
    "coverage",
    *(f"l2_{c}" for c in PAPER_COLUMNS),
    *(f"maoe_{c}" for c in PAPER_COLUMNS),
    "arrival_accuracy",
    *RATES,
    "final_distance_m",
)


def csv_row(cell: dict[str, Any]) -> list[str]:
    """One cell's CSV row: CityWalker's columns for open loop, the rates (fractions) for closed loop."""
    summary = cell["summary"]
    table, rates = summary.get("citywalk") or {}, summary.get("rates") or {}
    values: list[Any] = [table.get("l2", {}).get(c) for c in PAPER_COLUMNS]
    values += [table.get("maoe", {}).get(c) for c in PAPER_COLUMNS]
    values += [table.get("arrival_accuracy")] + [rates.get(k) for k in RATES] + [rates.get("final_distance_m")]
    head = [cell["entry"], cell["agent"], cell["suite"], cell["mode"], summary["num_scenes"]]
    return [*map(printable, head), f"{summary['coverage']:.6f}", *("" if v is None else f"{v:.6f}" for v in values)]


def _number(value: float | None, digits: int) -> str:
    return "\u2013" if value is None else f"{value:.{digits}f}"


def html_table(rows: Sequence[dict[str, Any]], table_id: str, run_href) -> str:
    """The group's sortable HTML table; each entry links to its run report (``run_href(cell)``)."""
    entries = [(_entry_cell(c, run_href(c)), c["summary"], c.get("ci")) for c in rows]
    return summary_table(entries, rows[0]["mode"], table_id)


def _entry_cell(cell: dict[str, Any], href: str) -> str:
    name = rh.esc(cell["entry"])
    return f'<td data-v="{name}"><a href="{rh.esc(href)}">{name}</a></td>'


WALK_COLUMNS = {
    "open-loop": ["samples", "mean L2 (m)", "mean MAOE (deg)"],
    "closed-loop": ["arrived", "safe", "final distance (m)", "events"],
}


def walk_texts(row, mode: str) -> list[str]:
    """A walk's numbers as the drill-down and ``compare.html`` print them (:data:`WALK_COLUMNS`)."""
    if row.outcome != "scored" or not row.details:
        return ["\u2013"] * len(WALK_COLUMNS[mode])
    if mode == "open-loop":
        subs = row.subscores
        return [str(len(row.details["steps"])), _number(subs.get("l2"), 2), _number(subs.get("maoe"), 1)]
    d, yes = row.details, {True: "yes", False: "no"}
    events = [name.replace("_", " ") for name in EVENTS if d.get(f"{name}_step") is not None]
    return [
        yes[bool(d["arrived"])],
        yes[bool(d["safe"])],
        _number(d["final_distance_m"], 2),
        ", ".join(events) or "none",
    ]


def _short(row, mode: str) -> str:
    """One walk of one entry in a drill-down cell."""
    if row is None:
        return "not run"
    if row.outcome != "scored":
        return row.outcome
    texts = walk_texts(row, mode)
    if mode == "open-loop":
        return f"L2 {texts[1]} m"
    return "success" if row.details["success"] else ("arrived, " if row.details["arrived"] else "") + texts[3]


def walk_group(rows: Sequence[dict[str, Any]], stored: list[dict], pages, index: int) -> tuple[str, dict[str, Any]]:
    """A walking group's drill-down: every walk, per entry how it went, its walk page, the comparison.

    Args:
        rows: The group's cells.
        stored: Per cell, its rows by scene id.
        pages: ``pages(cell, row)``: the row's walk page relative to the leaderboard (or None).
        index: The group's number (the ids of its tables, the comparison's cell).

    Returns:
        (the HTML, the group's entry for ``compare.html``).
    """
    mode = rows[0]["mode"]
    walk_ids = sorted({s for by_id in stored for s in by_id})
    body, scenes = [], []
    chosen = ",".join(str(i) for i in range(len(rows)))
    for number, walk_id in enumerate(walk_ids):
        found = [by_id.get(walk_id) for by_id in stored]
        links = [pages(c, r) for c, r in zip(rows, found, strict=True)]
        kind = next(r.scenario_type for r in found if r is not None)
        cells = [rh.cell(walk_id), rh.cell(kind)]
        for row, link in zip(found, links, strict=True):
            text = rh.esc(_short(row, mode))
            cells.append(rh.cell(f'<a href="{rh.esc(link)}">{text}</a>' if link else text, text, raw=True))
        compare = f'<a href="{COMPARE_NAME}#cell={index}&amp;scene={number}&amp;e={chosen}">compare</a>'
        body.append(f'<tr data-type="{rh.esc(kind)}">{"".join(cells)}{rh.cell(compare, "", raw=True)}</tr>')
        values = [None if r is None else {"outcome": r.outcome, "texts": walk_texts(r, mode)} for r in found]
        scores = [_short(r, mode) for r in found]
        scenes.append({"id": walk_id, "type": kind, "pages": links, "scores": scores, "values": values})
    table_id = f"scenes-{index}"
    types = ("type", "walk type", sorted({s["type"] for s in scenes}))
    headers = ["walk", "type", *[c["entry"] for c in rows], "side by side"]
    html_out = rh.filter_bar(table_id, [types]) + rh.table(headers, body, table_id=table_id, tall=True)
    entry = {"label": heading(rows[0]["suite"], rows), "mode": mode, "entries": [c["entry"] for c in rows]}
    return html_out, entry | {"columns": WALK_COLUMNS[mode], "scenes": scenes}
