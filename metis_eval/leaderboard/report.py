"""Leaderboard reports: markdown, CSV, JSON and a self-contained HTML page with plots.

The HTML page (offline: CSS and JavaScript inline) sorts its tables by any column, explains
the abbreviations, shows EPDMS per scenario type and per scene as heatmaps that print their
values, histograms of EPDMS and each sub-score per entry, filters scenes by scenario type and
failed sub-score, and links every entry's run report, every scene page and ``compare.html``
(one scene of any number of entries side by side).

Values are fractions in the JSON and CSV and x 100 in the tables (as the paper prints them).
The best value of each column is bold among rows that do not use an oracle; oracle best-of-N
rows are marked with a dagger, as the paper marks privileged selection.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import sqlite3
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from metis_eval.leaderboard import walk_report
from metis_eval.names import safe_name
from metis_eval.report import REPORT_NAME, scene_page_name, write_run_report
from metis_eval.report import html as rh
from metis_eval.report.charts import histograms
from metis_eval.report.compare import COMPARE_NAME, write_compare_page
from metis_eval.report.run_report import METRICS, scene_failures, score_values
from metis_eval.rollout import HEADLINE
from metis_eval.runs.store import DB_NAME, ResultStore, SceneRow
from metis_eval.text import printable, printable_lines

ORACLE_MARK = "\u2020"
COLUMNS = ("epdms", "pdms", *HEADLINE, "stage1", "stage2")


def cell_values(cell: dict[str, Any]) -> dict[str, float | None]:
    """The numeric columns of one cell; a stage the protocol does not drive is None (one-stage has no stage 2)."""
    summary = cell["summary"]
    return {
        "epdms": summary["epdms"],
        "pdms": summary["pdms"],
        **{k: summary["subscores"][k] for k in HEADLINE},
        "stage1": summary["stages"].get("1"),
        "stage2": summary["stages"].get("2"),
    }


def groups(cells: Sequence[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Cells by (suite, mode), entries in config order."""
    out: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for cell in cells:
        out.setdefault((cell["suite"], cell["mode"]), []).append(cell)
    return out


def heading(suite: str, rows: Sequence[dict[str, Any]]) -> str:
    """A table's title: the suite and how it was run (mode, protocol, traffic)."""
    return f"{suite}, {rows[0].get('label', rows[0]['mode'])}"


def _best(rows: Sequence[dict[str, Any]]) -> dict[str, float]:
    fair = [cell_values(c) for c in rows if not c["oracle"]]
    return {k: max((v[k] for v in fair if v[k] is not None), default=None) for k in COLUMNS} if fair else {}


def _label(cell: dict[str, Any]) -> str:
    return cell["entry"] + (f" {ORACLE_MARK}" if cell["oracle"] else "")


HEADER = ("entry", "EPDMS [95% CI]", "PDMS", "coverage", *[k.upper() for k in HEADLINE], "stage 1", "stage 2")


def table_row(cell: dict[str, Any], best: dict[str, float]) -> list[tuple[str, bool]]:
    """(text, bold) per column of one cell: values x 100, the best non-oracle values bold."""
    values = cell_values(cell)

    def number(key: str, extra: str = "") -> tuple[str, bool]:
        if values[key] is None:
            return "\u2013", False
        bold = not cell["oracle"] and bool(best) and values[key] == best[key]
        return f"{100 * values[key]:.1f}{extra}", bold

    low, high = cell["ci"]
    coverage = f"{cell['summary']['coverage'] * 100:.0f}% of {cell['summary']['num_scenes']}"
    interval = (f"[{100 * low:.1f}, {100 * high:.1f}]", False)
    row = [(_label(cell), False), number("epdms"), interval, number("pdms"), (coverage, False)]
    return row + [number(k) for k in HEADLINE] + [number("stage1"), number("stage2")]


def _markdown_cells(row: list[tuple[str, bool]]) -> list[str]:
    texts = [f"**{t}**" if b else t for t, b in row]
    return [texts[0], f"{texts[1]} {texts[2]}", *texts[3:]]


def markdown(name: str, cells: Sequence[dict[str, Any]]) -> str:
    """The leaderboard as markdown tables, one per suite and mode."""
    lines = [f"# {name}", ""]
    for (suite, _), rows in groups(cells).items():
        if rows[0].get("task") == "walk":
            lines += walk_report.markdown_group(suite, rows)
            continue
        best = _best(rows)
        lines += [f"## {heading(suite, rows)}", "", "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
        lines += ["| " + " | ".join(_markdown_cells(table_row(c, best))) + " |" for c in rows]
        lines.append("")
    lines += _notes(cells)
    return printable_lines("\n".join(lines)) + "\n"  # names, ids and notes are data: no control character


def _notes(cells: Sequence[dict[str, Any]]) -> list[str]:
    if any(c.get("task") == "walk" for c in cells):
        return [walk_report.NOTES + "\n", *_failures_and_notes(cells)]
    lines = [
        "Values x 100. EPDMS is the mean over every scene (a scene that did not score counts as 0); "
        "the interval is a 95% bootstrap over scenes (1000 resamples, seed 0). Sub-scores are stage 1's; "
        "stage columns average scored scenes. Bold: best among rows without an oracle.",
    ]
    if any(c["oracle"] for c in cells):
        lines.append(
            f"{ORACLE_MARK} oracle best-of-N: the sample is chosen with the ground truth (oracle_ade: closest "
            "to the logged expert; oracle_pdm: highest EPDMS against the log), which reads privileged state; "
            "an upper bound, not a comparable entry."
        )
    return [line + "\n" for line in lines] + _failures_and_notes(cells)


def _failures_and_notes(cells: Sequence[dict[str, Any]]) -> list[str]:
    """Every cell's scenes that did not score, and the entries' notes."""
    lines = []
    for cell in cells:
        failed = cell["summary"]["failed"]
        if failed:
            names = ", ".join(f"{f['scene_id']} ({f['outcome']})" for f in failed[:5])
            more = f" and {len(failed) - 5} more" if len(failed) > 5 else ""
            lines.append(f"{cell['entry']} / {cell['suite']} / {cell['mode']}: not scored: {names}{more}.")
    notes = {c["entry"]: c["note"] for c in cells if c.get("note")}
    lines += [f"{entry}: {note}" for entry, note in notes.items()]
    return [line + "\n" for line in lines]


def write_csv(path: Path, cells: Sequence[dict[str, Any]]) -> None:
    """One row per cell, fractions (a walking board: CityWalker's metres and degrees, the rates' fractions)."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        if any(c.get("task") == "walk" for c in cells):
            writer.writerow(walk_report.CSV_HEADER)
            writer.writerows(walk_report.csv_row(c) for c in cells)
            return
        writer.writerow(
            ["entry", "agent", "suite", "mode", "protocol", "traffic", "oracle", "num_scenes", "coverage"]
            + ["ci_low", "ci_high", *COLUMNS]
        )
        for c in cells:
            values = cell_values(c)
            writer.writerow(
                [printable(v) for v in (c["entry"], c["agent"], c["suite"], c["mode"])]
                + [printable(c.get("protocol", "")), printable(c.get("traffic", ""))]
                + [c["oracle"], c["summary"]["num_scenes"]]
                + [f"{c['summary']['coverage']:.6f}", f"{c['ci'][0]:.6f}", f"{c['ci'][1]:.6f}"]
                + ["" if values[k] is None else f"{values[k]:.6f}" for k in COLUMNS]
            )


def _png(fig) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90, bbox_inches="tight")
    return base64.b64encode(buffer.getvalue()).decode()


def plots(cells: Sequence[dict[str, Any]]) -> dict[int, str]:
    """Base64 PNG per driving group (by its number in :func:`groups`): EPDMS with intervals, sub-scores, types.

    Walking groups have their tables only (their numbers are not scores out of 100).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = {}
    for index, ((suite, _), rows) in enumerate(groups(cells).items()):
        if rows[0].get("task") == "walk":
            continue
        fig, axes = plt.subplots(1, 3, figsize=(16, 4.2), gridspec_kw={"width_ratios": [1, 2, 2]}, layout="constrained")
        names = [_label(c) for c in rows]
        epdms = np.array([100 * c["summary"]["epdms"] for c in rows])
        ci = np.array([[100 * c["ci"][0], 100 * c["ci"][1]] for c in rows])
        axes[0].barh(names, epdms, xerr=[epdms - ci[:, 0], ci[:, 1] - epdms], color="#4c78a8", capsize=3)
        axes[0].set_xlabel("EPDMS (95% CI)")
        axes[0].invert_yaxis()
        width = 0.8 / max(len(rows), 1)
        for i, c in enumerate(rows):
            values = [100 * c["summary"]["subscores"][k] for k in HEADLINE]
            axes[1].bar(np.arange(len(HEADLINE)) + i * width, values, width, label=names[i])
        axes[1].set_xticks(np.arange(len(HEADLINE)) + 0.4 - width / 2, [k.upper() for k in HEADLINE])
        axes[1].set_ylabel("sub-score (stage 1)")
        axes[1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=4)
        _type_axis(fig, axes[2], rows, names)
        fig.suptitle(heading(suite, rows))
        out[index] = _png(fig)
        plt.close(fig)
    return out


def _type_axis(fig, ax, rows: Sequence[dict[str, Any]], names: list[str]) -> None:
    """EPDMS per scenario type as an image whose cells print their values, with a labelled colour bar."""
    import numpy as np

    kinds = sorted({k for c in rows for k in c["summary"]["by_type"]})
    grid = np.array([[100 * c["summary"]["by_type"].get(k, {}).get("epdms", np.nan) for k in kinds] for c in rows])
    image = ax.imshow(grid, aspect="auto", cmap="viridis", vmin=0, vmax=100)
    for (i, j), value in np.ndenumerate(grid):
        if np.isfinite(value):  # dark text on the light end of viridis, light text on the dark end
            ax.text(j, i, f"{value:.0f}", ha="center", va="center", fontsize=7, color="k" if value > 55 else "w")
    ax.set_xticks(range(len(kinds)), kinds, rotation=45, ha="right", fontsize=7)
    ax.set_yticks(range(len(rows)), names, fontsize=7)
    ax.set_title("EPDMS per scenario type", fontsize=9)
    fig.colorbar(image, ax=ax).set_label("EPDMS x 100 (0 worst, 100 best)", fontsize=8)


def _html_row(cell: dict[str, Any], best: dict[str, float]) -> str:
    """A table row: the entry (linking to its run report), then each column with its sort value."""
    texts = [f"<b>{rh.esc(t)}</b>" if b else rh.esc(t) for t, b in table_row(cell, best)]
    values = cell_values(cell)
    link = f'<a href="{rh.esc(_run_href(cell))}">{texts[0]}</a>'
    keys = ["epdms", "pdms", None, *HEADLINE, "stage1", "stage2"]
    numbers = [values.get(k) if k else cell["summary"]["coverage"] for k in keys]
    cells = [f'<td data-v="{rh.esc(cell["entry"])}">{link}</td>']
    cells.append(f'<td data-v="{rh.sort_key(numbers[0])}">{texts[1]} {texts[2]}</td>')
    cells += [f'<td data-v="{rh.sort_key(v)}">{t}</td>' for t, v in zip(texts[3:], numbers[1:], strict=True)]
    return "<tr>" + "".join(cells) + "</tr>"


def _entry_dir(cell: dict[str, Any]) -> str:
    """An entry's run directory relative to the leaderboard's (as ``Leaderboard.entry_dir`` names it)."""
    return safe_name(cell["entry"])


def _run_href(cell: dict[str, Any]) -> str:
    return f"{_entry_dir(cell)}/{REPORT_NAME}#run-{cell['config_hash'][:12]}"


STYLE = "img.plot{max-width:100%}"


def _scene_rows(out: Path, cell: dict[str, Any]) -> dict[str, SceneRow]:
    """A cell's rows by scene id, read from its entry's results store ({} if there is none or it cannot be read)."""
    run_dir = out / _entry_dir(cell)
    if not (run_dir / DB_NAME).is_file():
        return {}
    try:
        with ResultStore(run_dir) as store:
            return {r.scene_id: r for r in store.rows(cell["config_hash"], check=False)}
    except (OSError, ValueError, sqlite3.Error):  # e.g. a store of another schema version: the table says "-"
        return {}


def _type_heatmap(rows: Sequence[dict[str, Any]], index: int) -> str:
    """Entries x scenario types: EPDMS per type, each cell printing its value."""
    kinds = sorted({k for c in rows for k in c["summary"]["by_type"]})
    grid = [(_label(c), [c["summary"]["by_type"].get(k, {}).get("epdms") for k in kinds]) for c in rows]
    return rh.heatmap("entry", kinds, grid, label="EPDMS x 100 per scenario type", table_id=f"types-{index}")


def _scenes_section(
    rows: Sequence[dict[str, Any]], stored: list[dict[str, SceneRow]], index: int
) -> tuple[str, dict[str, Any]]:
    """The group's scenes (EPDMS per entry, links to each scene page and to the comparison).

    Args:
        rows: The group's cells.
        stored: Per cell, its rows by scene id.
        index: The group's number.

    Returns:
        (the HTML, the group's entry for ``compare.html``).
    """
    scene_ids = sorted({s for by_id in stored for s in by_id})
    table_id = f"scenes-{index}"
    body, compare, tokens = [], [], []
    for number, scene_id in enumerate(scene_ids):
        found = [by_id.get(scene_id) for by_id in stored]
        fails = [scene_failures(r) if r is not None else [] for r in found]  # an entry that did not run it: none
        scene = _compare_scene(rows, scene_id, found)
        compare.append(scene)
        tokens.append(_fail_tokens(fails))
        cells = [rh.cell(scene_id), rh.cell(scene["type"])]
        cells += [_scene_cell(r, p, f) for r, p, f in zip(found, scene["pages"], fails, strict=True)]
        chosen = ",".join(str(i) for i in range(len(rows)))
        link = f'<a href="{COMPARE_NAME}#cell={index}&amp;scene={number}&amp;e={chosen}">compare</a>'
        cells.append(rh.cell(link, "", raw=True))
        attrs = f'data-type="{rh.esc(scene["type"])}" data-fail="{" ".join(tokens[-1])}"'
        body.append(f"<tr {attrs}>{''.join(cells)}</tr>")
    headers = ["scene", "type", *[_label(c) for c in rows], "side by side"]
    types = ("type", "scenario type", sorted({s["type"] for s in compare}))
    filters = rh.filter_bar(table_id, [types, _fail_filter(rows, [set(t) for t in tokens])], note=rh.FAILED_NOTE)
    grid = rh.table(headers, body, table_id=table_id, tall=True)
    entry = {"label": heading(rows[0]["suite"], rows), "mode": rows[0]["mode"], "entries": [_label(c) for c in rows]}
    return filters + grid + rh.colour_bar("scene EPDMS x 100"), entry | {"scenes": compare}


def _compare_scene(rows: Sequence[dict[str, Any]], scene_id: str, found: list[SceneRow | None]) -> dict[str, Any]:
    """What ``compare.html`` shows of one scene: per entry its page, a short score and its scores."""
    pages = [_page(c, r) for c, r in zip(rows, found, strict=True)]
    scores = [f"{100 * r.epdms:.1f} ({r.outcome})" if r is not None else "not run" for r in found]
    values = [
        {"outcome": r.outcome, "epdms": r.epdms, "pdms": r.pdms, "sub": {k: r.subscores.get(k) for k in HEADLINE}}
        if r is not None
        else None
        for r in found
    ]
    kind = next(r.scenario_type for r in found if r is not None)
    return {"id": scene_id, "type": kind, "pages": pages, "scores": scores, "values": values}


def _fail_tokens(fails: list[list[str]]) -> list[str]:
    """A scene row's ``data-fail`` tokens: ``k`` (some entry failed sub-score k), ``k@i`` (entry i did), ``any``."""
    tokens: list[str] = []
    for i, failed in enumerate(fails):
        for key in [*failed, "any"] if failed else []:
            tokens += [key, f"{key}@{i}"]
    return list(dict.fromkeys(tokens))


def _fail_filter(rows: Sequence[dict[str, Any]], tokens: list[set[str]]) -> rh.Filter:
    """The "failed sub-score" select: per sub-score, any entry or one entry, with how many scenes match.

    Args:
        rows: The group's cells.
        tokens: Per scene, the tokens of its ``data-fail`` (:func:`_fail_tokens`).
    """
    choices = []
    for key in ("any", *HEADLINE):
        group = "any sub-score" if key == "any" else key.upper()
        options = [(key, "any entry"), *((f"{key}@{i}", _label(c)) for i, c in enumerate(rows))]
        choices += [(v, f"{group}: {text} ({sum(v in t for t in tokens)})", group) for v, text in options]
    return rh.Filter("fail", "failed sub-score", choices, match="token")


def _histograms(rows: Sequence[dict[str, Any]], stored: list[dict[str, SceneRow]]) -> str:
    """EPDMS and each sub-score over the group's scenes, a bar per entry in each bin."""
    return histograms(
        [(_label(c), score_values(list(by_id.values()))) for c, by_id in zip(rows, stored, strict=True)], METRICS
    )


def _page(cell: dict[str, Any], row: SceneRow | None) -> str | None:
    """A scene page's path relative to the leaderboard directory, if it was written."""
    name = scene_page_name(row.recording) if row is not None and row.recording else None
    return f"{_entry_dir(cell)}/{name}" if name else None


def _scene_cell(row: SceneRow | None, page: str | None, failed: list[str]) -> str:
    if row is None:
        return '<td data-v="" class="muted">-</td>'
    text = rh.pct(row.epdms) + ("" if row.outcome == "scored" else f" ({rh.esc(row.outcome)})")
    if page:
        text = f'<a href="{rh.esc(page)}" style="color:inherit">{text}</a>'
    tip = f"{row.outcome}: {row.error}" if row.error else row.outcome
    tip += f"; failed {', '.join(k.upper() for k in failed)}" if failed and row.outcome == "scored" else ""
    style = rh.heat_style(row.epdms)
    return f'<td class="heat" style="{style}" data-v="{rh.sort_key(row.epdms)}" title="{rh.esc(tip)}">{text}</td>'


def write_html(
    path: Path, name: str, cells: Sequence[dict[str, Any]], problems: Sequence[str] = ()
) -> list[dict[str, Any]]:
    """A self-contained page: sortable tables, heatmaps, every scene, the plots and the notes inline.

    Args:
        path: Where the page goes (entries' run directories are next to it).
        name: The leaderboard's title.
        cells: The cells (``run_leaderboard``'s JSON data).
        problems: Lines to show at the top (e.g. an entry's run report that could not be written).

    Returns:
        Per suite and mode, what ``compare.html`` offers (entries and scenes with their pages).
    """
    out, compare = path.parent, []
    figures = plots(cells)
    body = [f"<h1>{rh.esc(name)}</h1>", _contents(cells)]
    if any(c.get("task") != "walk" for c in cells):  # the driving columns' meanings
        body.append(rh.abbreviations())
    body += [f'<p class="outcome-fail">{rh.esc(p)}</p>' for p in problems]
    for index, ((suite, _), rows) in enumerate(groups(cells).items()):
        body.append(f'<h2 id="group-{index}">{rh.esc(heading(suite, rows))}</h2>')
        if rows[0].get("task") == "walk":
            section, entry = _walk_group(out, rows, index)
        else:
            section, entry = _drive_group(out, rows, index, figures.get(index, ""))
        body.append(section)
        compare.append(entry)
    body += [f"<p>{rh.esc(line.strip())}</p>" for line in _notes(cells)]
    body.append(rh.foxglove_note())
    path.write_text(rh.page(name, "".join(body), css=STYLE), encoding="utf-8")
    return compare


def _drive_group(out: Path, rows: Sequence[dict[str, Any]], index: int, figure: str) -> tuple[str, dict[str, Any]]:
    """One driving suite and mode: the table, per type, histograms, every scene, the plots.

    A task with other tables (walking) gets a function of its own beside this one, chosen in
    :func:`write_html` by its cells' task.

    Args:
        out: The leaderboard's directory.
        rows: The group's cells.
        index: The group's number (the ids of its tables).
        figure: Its base64 PNG from :func:`plots` ('' for none).

    Returns:
        (the HTML, the group's entry for ``compare.html``).
    """
    title = heading(rows[0]["suite"], rows)
    best = _best(rows)
    body = [rh.table(HEADER, [_html_row(c, best) for c in rows], table_id=f"board-{index}", titles=rh.column_titles())]
    stored = [_scene_rows(out, c) for c in rows]
    body += ["<h3>EPDMS per scenario type</h3>", _type_heatmap(rows, index)]
    body += ["<h3>Over the scenes</h3>", _histograms(rows, stored), "<h3>Scenes</h3>"]
    scenes, entry = _scenes_section(rows, stored, index)
    body.append(scenes)
    if figure:
        body.append(
            f'<figure><img class="plot" alt="{rh.esc(title)}" src="data:image/png;base64,{figure}"/>'
            f"<figcaption>{rh.esc(title)}: EPDMS with 95% intervals, sub-scores, EPDMS per type"
            "</figcaption></figure>"
        )
    return "".join(body), entry


def _walk_group(out: Path, rows: Sequence[dict[str, Any]], index: int) -> tuple[str, dict[str, Any]]:
    """One walking suite and mode: its table (:mod:`walk_report`) and every walk."""
    stored = [_scene_rows(out, c) for c in rows]
    table = walk_report.html_table(rows, f"board-{index}", _run_href)
    walks, entry = walk_report.walk_group(rows, stored, _page, index)
    return table + "<h3>Walks</h3>" + walks, entry


def _contents(cells: Sequence[dict[str, Any]]) -> str:
    links = [
        f'<a href="#group-{i}">{rh.esc(heading(suite, rows))}</a>'
        for i, ((suite, _), rows) in enumerate(groups(cells).items())
    ]
    entries = {c["entry"]: _entry_dir(c) for c in cells}
    reports = [f'<a href="{rh.esc(d)}/{REPORT_NAME}">{rh.esc(e)}</a>' for e, d in entries.items()]
    return (
        f'<p>Tables: {" · ".join(links)} · <a href="{COMPARE_NAME}">entries side by side</a></p>'
        f"<p>Run reports (every scene, playable): {' · '.join(reports)}</p>"
    )


def write_reports(out: Path, name: str, cells: Sequence[dict[str, Any]]) -> dict[str, Path]:
    """Write ``leaderboard.{md,csv,json,html}`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {ext: out / f"leaderboard.{ext}" for ext in ("md", "csv", "json", "html")}
    paths["md"].write_text(markdown(name, cells))
    write_csv(paths["csv"], cells)
    paths["json"].write_text(json.dumps({"name": name, "cells": list(cells)}, indent=1, sort_keys=True))
    problems = []
    for run_dir, entry in {out / _entry_dir(c): c["entry"] for c in cells}.items():
        if (run_dir / DB_NAME).is_file():  # each entry's report.html and scene pages, which this page links
            try:
                write_run_report(run_dir, entry=entry)
            except (OSError, ValueError, sqlite3.Error) as err:  # the tables stand without it: say so on the page
                problems.append(f"{run_dir.name}/{REPORT_NAME} not written: {err}")
    compare = write_html(paths["html"], name, cells, problems)
    write_compare_page(out, name, compare)
    return paths
