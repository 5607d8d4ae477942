"""Leaderboard reports: markdown, CSV, JSON and a self-contained HTML page with plots.

Values are fractions in the JSON and CSV and x 100 in the tables (as the paper prints them).
The best value of each column is bold among rows that do not use an oracle; oracle best-of-N
rows are marked with a dagger, as the paper marks privileged selection.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from metis_eval.rollout import HEADLINE

ORACLE_MARK = "\u2020"
COLUMNS = ("epdms", "pdms", *HEADLINE, "stage1", "stage2")


def cell_values(cell: dict[str, Any]) -> dict[str, float]:
    """The numeric columns of one cell."""
    summary = cell["summary"]
    return {
        "epdms": summary["epdms"],
        "pdms": summary["pdms"],
        **{k: summary["subscores"][k] for k in HEADLINE},
        "stage1": summary["stages"].get("1", 0.0),
        "stage2": summary["stages"].get("2", 0.0),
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
    return {k: max(v[k] for v in fair) for k in COLUMNS} if fair else {}


def _label(cell: dict[str, Any]) -> str:
    return cell["entry"] + (f" {ORACLE_MARK}" if cell["oracle"] else "")


HEADER = ("entry", "EPDMS [95% CI]", "PDMS", "coverage", *[k.upper() for k in HEADLINE], "stage 1", "stage 2")


def table_row(cell: dict[str, Any], best: dict[str, float]) -> list[tuple[str, bool]]:
    """(text, bold) per column of one cell: values x 100, the best non-oracle values bold."""
    values = cell_values(cell)

    def number(key: str, extra: str = "") -> tuple[str, bool]:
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
        best = _best(rows)
        lines += [f"## {heading(suite, rows)}", "", "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
        lines += ["| " + " | ".join(_markdown_cells(table_row(c, best))) + " |" for c in rows]
        lines.append("")
    lines += _notes(cells)
    return "\n".join(lines) + "\n"


def _notes(cells: Sequence[dict[str, Any]]) -> list[str]:
    lines = [
        "Values x 100. EPDMS is the mean over every scene (a scene that did not score counts as 0); "
        "the interval is a 95% bootstrap over scenes (1000 resamples, seed 0). Sub-scores are stage 1's; "
        "stage columns average scored scenes. Bold: best among rows without an oracle.",
    ]
    if any(c["oracle"] for c in cells):
        lines.append(
            f"{ORACLE_MARK} oracle best-of-N: the sample closest to the logged expert is chosen, "
            "which reads privileged ground truth; an upper bound, not a comparable entry."
        )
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
    """One row per cell, fractions."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["entry", "agent", "suite", "mode", "protocol", "traffic", "oracle", "num_scenes", "coverage"]
            + ["ci_low", "ci_high", *COLUMNS]
        )
        for c in cells:
            values = cell_values(c)
            writer.writerow(
                [c["entry"], c["agent"], c["suite"], c["mode"], c.get("protocol", ""), c.get("traffic", "")]
                + [c["oracle"], c["summary"]["num_scenes"]]
                + [f"{c['summary']['coverage']:.6f}", f"{c['ci'][0]:.6f}", f"{c['ci'][1]:.6f}"]
                + [f"{values[k]:.6f}" for k in COLUMNS]
            )


def _png(fig) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90, bbox_inches="tight")
    return base64.b64encode(buffer.getvalue()).decode()


def plots(cells: Sequence[dict[str, Any]]) -> list[tuple[str, str]]:
    """(caption, base64 PNG) per suite and mode: EPDMS with intervals, sub-scores, scenario types."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = []
    for (suite, _), rows in groups(cells).items():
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
        kinds = sorted({k for c in rows for k in c["summary"]["by_type"]})
        grid = np.array([[100 * c["summary"]["by_type"].get(k, {}).get("epdms", np.nan) for k in kinds] for c in rows])
        image = axes[2].imshow(grid, aspect="auto", cmap="viridis", vmin=0, vmax=100)
        axes[2].set_xticks(range(len(kinds)), kinds, rotation=45, ha="right", fontsize=7)
        axes[2].set_yticks(range(len(rows)), names, fontsize=7)
        axes[2].set_title("EPDMS per scenario type", fontsize=9)
        fig.colorbar(image, ax=axes[2])
        fig.suptitle(heading(suite, rows))
        out.append((heading(suite, rows), _png(fig)))
        plt.close(fig)
    return out


def _html_cells(row: list[tuple[str, bool]]) -> str:
    texts = [f"<b>{html.escape(t)}</b>" if b else html.escape(t) for t, b in row]
    merged = [texts[0], f"{texts[1]} {texts[2]}", *texts[3:]]
    return "<tr>" + "".join(f"<td>{t}</td>" for t in merged) + "</tr>"


STYLE = (
    "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse;font-size:13px}"
    "td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}td:first-child{text-align:left}"
    "img{max-width:100%}"
)


def write_html(path: Path, name: str, cells: Sequence[dict[str, Any]]) -> None:
    """A self-contained page: the tables, the notes and the plots inline."""
    body = [f"<h1>{html.escape(name)}</h1>"]
    for (suite, _), rows in groups(cells).items():
        best = _best(rows)
        body.append(f"<h2>{html.escape(heading(suite, rows))}</h2><table>")
        body.append("<tr>" + "".join(f"<th>{h}</th>" for h in HEADER) + "</tr>")
        body += [_html_cells(table_row(c, best)) for c in rows]
        body.append("</table>")
    body += [f"<p>{html.escape(line.strip())}</p>" for line in _notes(cells)]
    for caption, data in plots(cells):
        body.append(f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}"/></figure>')
    head = f"<meta charset='utf-8'><title>{html.escape(name)}</title><style>{STYLE}</style>"
    path.write_text(f"<!doctype html><html><head>{head}</head><body>{''.join(body)}</body></html>")


def write_reports(out: Path, name: str, cells: Sequence[dict[str, Any]]) -> dict[str, Path]:
    """Write ``leaderboard.{md,csv,json,html}`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {ext: out / f"leaderboard.{ext}" for ext in ("md", "csv", "json", "html")}
    paths["md"].write_text(markdown(name, cells))
    write_csv(paths["csv"], cells)
    paths["json"].write_text(json.dumps({"name": name, "cells": list(cells)}, indent=1, sort_keys=True))
    write_html(paths["html"], name, cells)
    return paths
