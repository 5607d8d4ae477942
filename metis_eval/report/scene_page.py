"""A scene page: the rollout played in the browser from its recording (one self-contained file).

The page is a function of the recording alone (and of the links it is given), so a run's
scene pages are rebuilt only when their recording changes (:data:`MARKER` names its sha256).
"""

from __future__ import annotations

from typing import Any

from metis_eval.recording.reader import Recording
from metis_eval.report.assets import SCENE_CSS, SCENE_JS
from metis_eval.report.extract import EVENT_NAMES
from metis_eval.report.html import column_titles, esc, foxglove_note, json_script, page, pct, table
from metis_eval.rollout import HEADLINE

PAGE_VERSION = 1
MARKER = "<!-- metis-eval scene page v{version} of recording sha256 {digest} -->\n"
EVENT_COLOURS = {"collision": "#e02020", "contact": "#f08a1c", "offroad": "#8a5a00", "red_light": "#9a4fd6"}
LEGEND = (
    ("b", "#f2d41c", "ego"),
    ("b", "#3b6fd8", "vehicle"),
    ("b", "#f08a1c", "pedestrian"),
    ("b", "#9a4fd6", "bicycle"),
    ("b", "#7a7a7a", "static object"),
    ("i", "#12b5c9", "plan"),
    ("i", "#d63aa8", "plan as tracked (4 s)"),
    ("i", "#d62828", "driven path"),
    ("i", "#2a9d8f", "route"),
    ("i", "#1bbf3a", "stop line: green / yellow / red light"),
)


def marker(digest: str) -> str:
    """The first line of a page made from the recording with sha256 ``digest``."""
    return MARKER.format(version=PAGE_VERSION, digest=digest)


def scene_page(recording: Recording, data: dict[str, Any], *, report_href: str, mcap_href: str, digest: str) -> str:
    """The scene page's HTML.

    Args:
        recording: The recording (header and result are shown).
        data: :func:`metis_eval.report.extract.scene_data` of it.
        report_href: Link back to the run's report.
        mcap_href: Link to the recording file.
        digest: sha256 of the recording's bytes (written into :func:`marker`).
    """
    header = recording.header
    body = [
        _header(recording, report_href, mcap_href),
        '<div class="player"><div class="stage"><div class="view">',
        '<canvas id="view" width="880" height="600" role="img" aria-label="top-down view of the rollout"></canvas>',
        '<div id="camera-box" hidden><img id="camera" alt="front camera frame"><div id="camera-caption"></div></div>',
        "</div>",
        _controls(data),
        _legend(),
        '<p class="note hide-embed">Drag to pan, mouse wheel to zoom, double-click to fit; space plays or pauses, '
        "arrow keys step.</p></div>",
        '<div class="side"><h3>Now</h3><div id="tick-info" aria-live="polite"></div>',
        "<h3>Scene scores</h3>",
        _scores_table(recording),
        f"<h3>{'Frames' if recording.mode == 'pseudo' else 'Plans and events'}</h3>",
        _steps_table(data),
        "</div></div>",
        foxglove_note(),
        json_script("scene-data", data),
    ]
    title = f"{header['scene_id']} ({header['mode']}, {header['agent']})"
    return marker(digest) + page(title, "".join(body), css=SCENE_CSS, scripts=[SCENE_JS])


def _header(recording: Recording, report_href: str, mcap_href: str) -> str:
    header, result = recording.header, recording.result or {}
    names = {
        "scenario_type": "type",
        "agent": "agent",
        "mode": "mode",
        "suite": "suite",
        "traffic": "traffic",
        "protocol": "protocol",
    }
    facts = " \u00b7 ".join(esc(f"{label}: {header.get(k, '')}") for k, label in names.items())
    outcome = str(result.get("outcome", "unfinished (no result recorded)"))
    klass = "outcome-scored" if outcome == "scored" else "outcome-fail"
    line = f'<span class="{klass}">{esc(outcome)}</span>'
    if result:
        line += f" \u00b7 EPDMS {pct(result.get('epdms'))} \u00b7 PDMS {pct(result.get('pdms'))}"
    error = f'<p class="outcome-fail">{esc(result["error"])}</p>' if result.get("error") else ""
    return (
        f'<p class="hide-embed"><a href="{esc(report_href)}">&larr; run report</a> \u00b7 '
        f'<a href="{esc(mcap_href)}" download>recording (.mcap)</a> '
        '<span class="muted">open it in Foxglove or Lichtblick (note at the bottom)</span></p>'
        f'<h1>{esc(header["scene_id"])}</h1><p class="hide-embed">{facts}</p><p>outcome: {line}</p>{error}'
    )


def _controls(data: dict[str, Any]) -> str:
    ticks = data["ticks"]
    span = max(len(ticks) - 1, 1)
    marks = []
    for i, tick in enumerate(ticks):
        if tick["ev"]:
            names = data["plans"][tick["p"]]["evs"]
            colour = EVENT_COLOURS.get(names[0], "#e02020") if names else "#e02020"
            marks.append(
                f'<span style="left:{100 * i / span:.2f}%;background:{colour}" title="{esc(", ".join(names))}"></span>'
            )
    speeds = "".join(
        f'<option value="{v}"{" selected" if v == "1" else ""}>{v}x</option>' for v in ("0.25", "0.5", "1", "2", "4")
    )
    return (
        '<div class="controls"><button id="play" type="button" aria-pressed="false">Play</button>'
        '<span class="timeline"><input type="range" id="slider" min="0" '
        f'max="{len(ticks) - 1}" value="0" step="1" aria-label="time">'
        f'<span class="marks" aria-hidden="true">{"".join(marks)}</span></span>'
        '<span id="time"></span>'
        f'<label>speed <select id="speed">{speeds}</select></label>'
        '<label><input type="checkbox" id="follow"> follow ego</label></div>'
    )


def _legend() -> str:
    items = "".join(
        f'<span><{tag} style="background:{colour}"></{tag}>{esc(text)}</span>' for tag, colour, text in LEGEND
    )
    return f'<div class="legend">{items}</div>'


def _scores_table(recording: Recording) -> str:
    result = recording.result
    if not result:
        return '<p class="muted">no result recorded (the run was cut before this scene ended)</p>'
    keys = subscore_keys([result.get("subscores", {})] + [s.get("subscores", {}) for s in result.get("stages", [])])
    rows = [score_row("scene", result, keys)]
    rows += [score_row(f"stage {s.get('stage')}", s, keys) for s in result.get("stages", [])]
    headers = ["", "EPDMS", "PDMS", *[k.upper() for k in keys]]
    return table(headers, rows, klass="scores", titles=column_titles())


def subscore_keys(dicts: list[dict[str, Any]]) -> list[str]:
    """Every sub-score present, the headline ones first in their usual order."""
    found = {k for d in dicts for k in d}
    return [k for k in HEADLINE if k in found] + sorted(found - set(HEADLINE))


def score_row(name: str, values: dict[str, Any], keys: list[str]) -> str:
    """A ``<tr>``: ``name``, then EPDMS, PDMS and each of ``keys`` from ``values['subscores']`` (x 100)."""
    subs = values.get("subscores", {})
    cells = [pct(values.get("epdms")), pct(values.get("pdms")), *[_pct_any(subs.get(k)) for k in keys]]
    return f"<tr><td>{esc(name)}</td>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"


def _pct_any(value: Any) -> str:
    return pct(float(value)) if isinstance(value, int | float) else esc(value if value is not None else "-")


def _steps_table(data: dict[str, Any]) -> str:
    """One row per plan (closed loop) or frame (pseudo): its one-shot sub-scores and events."""
    first_tick: dict[int, int] = {}
    for i, tick in enumerate(data["ticks"]):
        first_tick.setdefault(tick["p"], i)
    keys = subscore_keys([p["sc"] for p in data["plans"]])
    rows = []
    for index, plan in enumerate(data["plans"]):
        events = ", ".join(plan["evs"]) or "-"
        klass = ' class="event"' if plan["evs"] else ""
        cells = [esc(plan["label"]), *[pct(plan["sc"].get(k)) for k in keys], esc(events)]
        rows.append(
            f'<tr data-plan="{index}" data-tick="{first_tick.get(index, 0)}"{klass}>'
            + "".join(f"<td>{c}</td>" for c in cells)
            + "</tr>"
        )
    if not keys:
        note = '<p class="muted">One-shot sub-scores per plan were not computed (score with --step-scores).</p>'
    else:
        note = ""
    headers = ["plan", *[k.upper() for k in keys], "events"]
    legend = ", ".join(f"{name}" for name in EVENT_NAMES)
    return (
        note
        + table(headers, rows, table_id="steps", klass="steps", titles=column_titles())
        + f'<p class="muted">events on the driven ticks: {esc(legend)}; click a row to jump to it.</p>'
    )
