"""A run directory's ``report.html`` and its ``scenes/<scene>.<mode>.html`` pages.

The report shows every run (config) the directory's results store holds: its headline, the
scores per scenario type as a heatmap, histograms of EPDMS and each sub-score over the scenes,
and every scene (outcome, error, stage scores and every sub-score) in a table that sorts and
filters by scenario type, outcome and failed sub-score; each scene links to its page, which
plays the rollout from the recording, and to the recording itself.

The pages carry the name of what ran: a leaderboard entry's name (the leaderboard passes it, and
``leaderboard.json`` beside an entry's directory holds it for a later ``metis-eval report``), else
the agents' names, not the directory's sanitised name.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sqlite3
import urllib.parse
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any

from metis_eval.names import safe_name
from metis_eval.report import html as h
from metis_eval.report.charts import histograms
from metis_eval.report.scene_page import marker, score_row, subscore_keys
from metis_eval.report.walk_report import walk_parts
from metis_eval.rollout import HEADLINE, OUTCOMES
from metis_eval.runs.store import DB_NAME, ResultStore, SceneRow, TamperedRowError
from metis_eval.runs.summary import summarize
from metis_eval.walking.summary import summarize_walks
from scenarios.suites import suite_task

REPORT_NAME = "report.html"
SCENES_DIR = "scenes"
SCENE_COLUMNS = ("scene", "type", "outcome", "EPDMS", "PDMS", *[k.upper() for k in HEADLINE], "stage 1", "stage 2")
METRICS = (("epdms", "EPDMS"), ("pdms", "PDMS"), *((k, k.upper()) for k in HEADLINE))  # what the histograms show
BOARD_JSON = "leaderboard.json"  # beside a leaderboard's entry directories: their entries' names


@dataclasses.dataclass(frozen=True)
class RunView:
    """One run (config) of a run directory, as the report shows it.

    Attributes:
        config_hash: Its key in the results store.
        config: What ran (``ScoreConfig.to_dict`` plus the checkpoint's sha256).
        rows: Its scenes' rows, in scene-id order.
        summary: Headline numbers recomputed from the rows.
        warning: Why the rows may not be trusted ('' when their digests check).
    """

    config_hash: str
    config: dict[str, Any]
    rows: list[SceneRow]
    summary: dict[str, Any]
    warning: str = ""

    @property
    def anchor(self) -> str:
        """The run's section id in ``report.html``."""
        return f"run-{self.config_hash[:12]}"

    @property
    def task(self) -> str:
        """``drive`` or ``walk``: what its suite asks (the config leaves it out: the suite decides it)."""
        return suite_task(str(self.config.get("suite")))

    @property
    def label(self) -> str:
        """How it ran, as tables name it (mode, protocol, traffic, tracker)."""
        c = self.config
        if self.task == "walk":
            return f"walking {str(c.get('mode')).replace('-', ' ')}"
        how = f"pseudo, {c.get('protocol')}" if c.get("mode") == "pseudo" else "closed loop"
        lqr = "" if c.get("lqr", "navsim") == "navsim" else f", {c.get('lqr')} LQR"
        return f"{how}, {c.get('traffic')} traffic{lqr}"

    def title(self, name: str = "") -> str:
        """The run's heading: ``name`` (a leaderboard entry's; default: the agent's) on its suite."""
        return f"{name or self.config.get('agent')} on {self.config.get('suite')} ({self.label})"


def load_runs(run_dir: Path) -> list[RunView]:
    """Every run the directory's store holds, in the order they were first started."""
    out = []
    with ResultStore(run_dir) as store:
        for config_hash, config in store.configs().items():
            warning = ""
            try:
                rows = store.rows(config_hash)
            except TamperedRowError as err:  # still shown, under a warning: `verify` says which
                rows, warning = store.rows(config_hash, check=False), f"{err}; run metis-eval verify"
            summary = _summary(config, rows, _expected(run_dir, config_hash))
            out.append(RunView(config_hash, config, rows, summary, warning))
    return out


def _summary(config: dict[str, Any], rows: list[SceneRow], expected: int | None) -> dict[str, Any]:
    """Driving's headline, or a walking run's (CityWalker's table or the rates)."""
    if suite_task(str(config.get("suite"))) == "walk":
        return summarize_walks(rows, mode=str(config.get("mode")), expected=expected)
    return summarize(rows, expected=expected)


def _expected(run_dir: Path, config_hash: str) -> int | None:
    """Scenes the run was asked for, from its summary file (missing scenes count as 0)."""
    path = run_dir / f"summary-{config_hash[:12]}.json"
    try:
        return int(json.loads(path.read_text())["summary"]["num_scenes"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def scene_page_name(recording: str) -> str | None:
    """The scene page of a row's recording, relative to the run directory (None: no recording)."""
    name = Path(recording).name
    if not name.endswith(".mcap"):
        return None
    return f"{SCENES_DIR}/{safe_name(name[: -len('.mcap')])}.html"


def write_scene_page(run_dir: Path, recording: str, *, entry: str = "", force: bool = False) -> tuple[str | None, str]:
    """Write (or keep, when it is up to date) the scene page of one recording.

    Args:
        run_dir: The run directory.
        recording: The row's recording path, relative to ``run_dir``.
        entry: The leaderboard entry's name the page is titled with ('': the recording's agent).
        force: Rebuild even a page made from the same recording bytes and name.

    Returns:
        (the page relative to ``run_dir`` or None, why there is none or '').
    """
    from scenarios.mcap_util import McapFileError

    name = scene_page_name(recording)
    source = (run_dir / recording).resolve()
    if name is None or not source.is_relative_to(run_dir.resolve()):
        return None, f"recording path {recording!r} is not a recording inside the run directory"
    try:
        digest = hashlib.sha256(source.read_bytes()).hexdigest()
    except OSError as err:
        return None, f"recording {recording} cannot be read: {err.strerror or err}"
    target = run_dir / name
    if not force and _made_from(target, digest, entry):
        return name, ""
    mcap = urllib.parse.quote(Path(os.path.relpath(source, target.parent.resolve())).as_posix())
    try:  # one unreadable recording costs its own page only
        text = _page_text(source, {"report_href": f"../{REPORT_NAME}", "mcap_href": mcap}, digest, entry)
    except (McapFileError, ValueError) as err:
        return None, str(err)
    _write(target, text)
    return name, ""


def _page_text(source: Path, links: dict[str, str], digest: str, entry: str) -> str:
    """The page of a driving recording (a scene page) or of a walk recording (a walk page)."""
    from metis_eval.walking.record import is_walk_recording, read_walk, read_walk_images

    if is_walk_recording(source):
        from metis_eval.report.walk_page import walk_data, walk_page

        walk = read_walk(source)
        return walk_page(walk, walk_data(walk, read_walk_images(source)), **links, digest=digest, name=entry)
    from metis_eval.recording.reader import read_recording
    from metis_eval.report.extract import scene_data
    from metis_eval.report.scene_page import scene_page

    rec = read_recording(source, images=True)
    return scene_page(rec, scene_data(rec), **links, digest=digest, name=entry)


def _made_from(page: Path, digest: str, entry: str) -> bool:
    """Whether ``page`` was made, by this version, from the recording with sha256 ``digest``, as ``entry``."""
    expected = marker(digest, entry).encode()
    try:
        with page.open("rb") as f:
            return f.read(len(expected)) == expected
    except OSError:
        return False


def _write(path: Path, text: str) -> None:
    """Write atomically: a reader never sees half a page."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_run_report(run_dir: str | os.PathLike, *, entry: str | None = None, force: bool = False) -> Path:
    """Write ``report.html`` and the scene pages of every recorded scene into ``run_dir``.

    Call it once a run has finished (``metis-eval score`` does; ``metis-eval report`` rebuilds).
    A scene page is rebuilt only when its recording (or the name it shows) changed, unless ``force``.

    Args:
        run_dir: The run directory.
        entry: The leaderboard entry it is the directory of (its name titles the pages); None:
            the one ``leaderboard.json`` beside it names, if any (see :func:`board_entry`).
        force: Rebuild every scene page.

    Raises:
        FileNotFoundError: If ``run_dir`` holds no results store.
    """
    run_dir = Path(run_dir)
    if not (run_dir / DB_NAME).is_file():
        raise FileNotFoundError(f"{run_dir}: no {DB_NAME} (not a run directory)")
    entry = board_entry(run_dir) if entry is None else entry
    runs = load_runs(run_dir)
    pages: dict[str, tuple[str | None, str]] = {}
    for run in runs:
        for row in run.rows:
            if row.recording and row.recording not in pages:
                pages[row.recording] = write_scene_page(run_dir, row.recording, entry=entry or "", force=force)
    path = run_dir / REPORT_NAME
    _write(path, report_html(runs, pages, folder=run_dir.resolve().name, entry=entry or ""))
    return path


def board_entry(run_dir: Path) -> str | None:
    """The name of the leaderboard entry ``run_dir`` belongs to, from ``leaderboard.json`` beside it.

    A leaderboard names each entry's directory after the entry, sanitised (``Human (logged
    expert)`` runs in ``Human__logged_expert_``); its JSON keeps the real names. None when
    there is no leaderboard there or none of its entries has this directory.
    """
    path = run_dir.resolve().parent / BOARD_JSON
    if not path.is_file():
        return None
    try:
        cells = json.loads(path.read_text(encoding="utf-8")).get("cells", [])
    except (OSError, ValueError, AttributeError) as err:  # a damaged board must not cost the run its report
        warnings.warn(f"{path}: not read ({err}); the run report is titled with the agents' names", stacklevel=2)
        return None
    names = [str(c.get("entry")) for c in cells if isinstance(c, dict) and "entry" in c]
    found = [n for n in dict.fromkeys(names) if safe_name(n) == run_dir.resolve().name]
    return found[0] if found else None


def agents_name(runs: list[RunView]) -> str:
    """The agents of ``runs``, in order, as one name ('' when there are none)."""
    return ", ".join(dict.fromkeys(str(r.config.get("agent")) for r in runs))


def after_run(run_dir: str | os.PathLike) -> str:
    """Write the run's report at the end of ``metis-eval score``; the line to print on stderr.

    A report that cannot be written (a full disk, a read-only folder) costs the run nothing:
    its rows and recordings are already committed, so the reason is returned, not raised.
    """
    try:
        return f"report: {write_run_report(run_dir)}"
    except (OSError, ValueError, sqlite3.Error) as err:
        return f"report not written: {err}"


def report_html(runs: list[RunView], pages: dict[str, tuple[str | None, str]], *, folder: str, entry: str = "") -> str:
    """The report page: an overview of the runs, then a section per run.

    Args:
        runs: The directory's runs.
        pages: Per recording, (its scene page or None, why there is none).
        folder: The run directory's name (the rebuild command names it).
        entry: The leaderboard entry's name; '': the page is titled with the agents' names.
    """
    name = entry or agents_name(runs) or folder
    body = [f"<h1>Run report: {h.esc(name)}</h1>"]
    if not runs:
        body.append('<p class="muted">No run has started in this directory yet.</p>')
    else:
        body.append(
            f"<p>{len(runs)} run(s) in this directory; rebuild this page with <code>metis-eval report "
            f"{h.esc(folder)}</code>.</p>"
        )
        body.append(_overview(runs))
    if any(run.task == "drive" for run in runs):
        body.append(h.abbreviations())
    body += [_section(run, pages, entry) for run in runs]
    body.append(h.foxglove_note())
    return h.page(f"Run report: {name}", "".join(body))


def headline_cells(summary: dict[str, Any]) -> list[str]:
    """EPDMS, PDMS, coverage, the sub-scores and the stages of a summary as ``<td>`` cells."""
    stages = summary.get("stages", {})
    cov = summary["coverage"]
    cells = [h.heat_cell(summary["epdms"]), h.cell(h.pct(summary["pdms"]), summary["pdms"])]
    cells.append(h.cell(f"{100 * cov:.0f}% of {summary['num_scenes']}", cov))
    cells += [h.cell(h.pct(summary["subscores"].get(k)), summary["subscores"].get(k)) for k in HEADLINE]
    return cells + [h.cell(h.pct(stages.get(s)), stages.get(s)) for s in ("1", "2")]


HEADLINE_COLUMNS = ("EPDMS", "PDMS", "coverage", *[k.upper() for k in HEADLINE], "stage 1", "stage 2")


def _overview(runs: list[RunView]) -> str:
    rows = []
    for run in runs:
        link = f'<a href="#{run.anchor}">{h.esc(run.config.get("agent"))}</a>'
        cells = [
            h.cell(link, str(run.config.get("agent")), raw=True),
            h.cell(str(run.config.get("suite"))),
            h.cell(run.label, klass="text"),  # wraps: the table fits more often without scrolling
        ]
        rows.append("<tr>" + "".join(cells + _overview_cells(run)) + "</tr>")
    headers = ["agent", "suite", "how", *HEADLINE_COLUMNS]
    return h.table(headers, rows, table_id="runs", titles=h.column_titles())


def _overview_cells(run: RunView) -> list[str]:
    """A run's headline cells in the overview; a walking run's are in its section (other units)."""
    if run.task != "walk":
        return headline_cells(run.summary)
    cov = run.summary["coverage"]
    cells = [h.cell("walking: see below", klass="text"), h.cell("")]
    cells.append(h.cell(f"{100 * cov:.0f}% of {run.summary['num_scenes']}", cov))
    return cells + [h.cell("")] * (len(HEADLINE_COLUMNS) - 3)


def _section(run: RunView, pages: dict[str, tuple[str | None, str]], entry: str = "") -> str:
    """A run's section: its facts, then what :func:`run_parts` shows of it."""
    c, summary = run.config, run.summary
    facts = [
        f"agent {c.get('agent')}",
        f"config {run.config_hash[:12]}",
        f"checkpoint {str(c.get('checkpoint_sha256') or '')[:12] or 'none'}",
        f"agent options {json.dumps(c.get('agent_options') or {}, sort_keys=True)}",
    ]
    if run.task == "drive":  # a walk has no tracker and no human filter
        facts += [f"tracker {c.get('lqr')}", f"human filter {c.get('human_filter')}"]
    outcomes = ", ".join(f"{k} {v}" for k, v in summary["outcomes"].items() if v or k == "scored")
    parts = [
        f'<section id="{h.esc(run.anchor)}"><h2>{h.esc(run.title(entry))}</h2>',
        f'<p class="muted">{h.esc(" · ".join(facts))}</p>',
        f'<p class="outcome-fail">{h.esc(run.warning)}</p>' if run.warning else "",
        f"<p>outcomes: {h.esc(outcomes)} (a scene that did not score counts as 0)</p>",
        *(walk_parts if run.task == "walk" else run_parts)(run, pages, entry or str(c.get("agent"))),
        "</section>",
    ]
    return "".join(parts)


def run_parts(run: RunView, pages: dict[str, tuple[str | None, str]], name: str) -> list[str]:
    """What a driving run's section shows: headline, per type, histograms, every scene.

    Driving's tables; a task with other columns (walking) gets a function of its own beside
    this one, chosen by :func:`_section`.
    """
    return [
        h.table(
            HEADLINE_COLUMNS,
            ["<tr>" + "".join(headline_cells(run.summary)) + "</tr>"],
            klass="scores",
            titles=h.column_titles(),
        ),
        "<h3>By scenario type</h3>",
        _type_heatmap(run),
        "<h3>Over the scenes</h3>",
        histograms([(name, score_values(run.rows))], METRICS),
        "<h3>Scenes</h3>",
        _scenes(run, pages),
    ]


def score_values(rows: list[SceneRow]) -> dict[str, list[float]]:
    """EPDMS, PDMS and each sub-score per scene (a scene that did not score: 0), for :data:`METRICS`."""
    out: dict[str, list[float]] = {key: [] for key, _ in METRICS}
    for row in rows:
        scored = row.outcome == "scored"
        values = {"epdms": row.epdms, "pdms": row.pdms, **row.subscores}
        for key in out:
            value = values.get(key)
            if not scored:
                out[key].append(0.0)
            elif isinstance(value, int | float):
                out[key].append(float(value))
    return out


def _type_heatmap(run: RunView) -> str:
    """Scenario types x (EPDMS, PDMS, sub-scores): the mean over the type's scenes, failed = 0."""
    by_type: dict[str, list[SceneRow]] = defaultdict(list)
    for row in run.rows:
        by_type[row.scenario_type].append(row)
    rows = []
    for kind, members in sorted(by_type.items()):

        def mean(get, members=members) -> float:
            return sum(get(r) if r.outcome == "scored" else 0.0 for r in members) / len(members)

        values = [mean(lambda r: r.epdms), mean(lambda r: r.pdms)]
        values += [mean(lambda r, k=k: float(r.subscores.get(k, 0.0))) for k in HEADLINE]
        rows.append((f"{kind} ({len(members)})", values))
    columns = ["EPDMS", "PDMS", *[k.upper() for k in HEADLINE]]
    return h.heatmap("scenario type (scenes)", columns, rows, label="mean score x 100", table_id=f"types-{run.anchor}")


def _scenes(run: RunView, pages: dict[str, tuple[str | None, str]]) -> str:
    """Every scene: filters (type, outcome), then the sortable table with a detail row each."""
    table_id = f"scenes-{run.anchor}"
    types = sorted({r.scenario_type for r in run.rows})
    outcomes = [o for o in OUTCOMES if any(r.outcome == o for r in run.rows)]
    failing = fail_filter([scene_failures(r) for r in run.rows])
    filters = h.filter_bar(
        table_id, [("type", "scenario type", types), ("outcome", "outcome", outcomes), failing], note=h.FAILED_NOTE
    )
    rows = [_scene_rows(run, i, row, pages.get(row.recording, (None, ""))) for i, row in enumerate(run.rows)]
    headers = [*SCENE_COLUMNS, "files", "error"]
    note = (
        '<p class="muted">Click a header to sort (again to reverse); + opens every sub-score of each stage; '
        "the scene name plays the rollout.</p>"
    )
    return filters + note + h.table(headers, rows, table_id=table_id, titles=h.column_titles(), tall=True)


def scene_failures(row: SceneRow) -> list[str]:
    """The headline sub-scores ``row`` failed (see ``html.FAILED_NOTE``)."""
    return h.failed(row.subscores, row.outcome == "scored", HEADLINE)


def fail_tokens(failures: list[str]) -> str:
    """A row's ``data-fail``: each failed sub-score, and ``any`` if there is one."""
    return " ".join([*failures, "any"] if failures else [])


def fail_filter(failures: list[list[str]]) -> h.Filter:
    """The "failed sub-score" select: a choice per sub-score, with how many of the rows failed it."""
    choices = [("any", f"any ({sum(1 for f in failures if f)})", "")]
    choices += [(k, f"{k.upper()} ({sum(1 for f in failures if k in f)})", "") for k in HEADLINE]
    return h.Filter("fail", "failed sub-score", choices, match="token")


def _scene_rows(run: RunView, index: int, row: SceneRow, page: tuple[str | None, str]) -> str:
    """A scene's row and its (hidden) detail row."""
    rid = f"r-{run.config_hash[:12]}-{index}"
    href, problem = page
    stages = {str(s.get("stage")): s for s in row.stages}
    toggle = (
        f'<button type="button" class="toggle" data-row="{rid}" aria-expanded="false" '
        'title="every sub-score of each stage">+</button> '
    )
    name = f'<a href="{h.esc(href)}">{h.esc(row.scene_id)}</a>' if href else h.esc(row.scene_id)
    scored = row.outcome == "scored"
    cells = [
        h.cell(toggle + name, row.scene_id, raw=True),
        h.cell(row.scenario_type, klass="text"),
        h.cell(row.outcome, klass="outcome-scored" if scored else "outcome-fail"),
        h.heat_cell(row.epdms),
        h.cell(h.pct(row.pdms), row.pdms),
        *[h.cell(h.pct(row.subscores.get(k)), row.subscores.get(k)) for k in HEADLINE],
        *[h.cell(h.pct(stages.get(s, {}).get("epdms")), stages.get(s, {}).get("epdms")) for s in ("1", "2")],
        h.cell(_files(href, row.recording, problem), "", raw=True),
        h.cell(_short(row.error), klass="text"),
    ]
    attrs = f'id="{rid}" data-type="{h.esc(row.scenario_type)}" data-outcome="{h.esc(row.outcome)}"'
    attrs += f' data-fail="{fail_tokens(scene_failures(row))}"'
    fail = "" if scored else ' class="fail"'
    main = f"<tr {attrs}{fail}>{''.join(cells)}</tr>"
    return main + _detail(rid, row, problem, len(SCENE_COLUMNS) + 2)


def _short(text: str, limit: int = 140) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "\u2026"


def _files(href: str | None, recording: str, problem: str) -> str:
    links = []
    if href:
        links.append(f'<a href="{h.esc(href)}">play</a>')
    if recording and scene_page_name(recording) is not None:
        links.append(f'<a href="{h.esc(urllib.parse.quote(recording))}" download>mcap</a>')
    if problem:
        links.append(f'<span class="outcome-fail" title="{h.esc(problem)}">no page</span>')
    return " · ".join(links) or '<span class="muted">not recorded</span>'


def _detail(rid: str, row: SceneRow, problem: str, width: int) -> str:
    """Every sub-score of each stage, the whole error, and where the scene's files are."""
    stages = list(row.stages)
    keys = subscore_keys([row.subscores] + [s.get("subscores", {}) for s in stages])
    lines = [score_row("scene", {"epdms": row.epdms, "pdms": row.pdms, "subscores": row.subscores}, keys)]
    lines += [score_row(f"stage {s.get('stage')}", s, keys) for s in stages]
    grid = h.table(["", "EPDMS", "PDMS", *[k.upper() for k in keys]], lines, klass="scores", titles=h.column_titles())
    facts = [
        f"attempts {row.attempts}",
        f"scenario hash {row.scenario_hash[:16] or '-'}",
        f"recording {row.recording or 'none'}",
    ]
    text = [f"<p>{h.esc(' · '.join(facts))}</p>"]
    if row.error:
        text.append(f'<p class="outcome-fail">error: {h.esc(row.error)}</p>')
    if problem:
        text.append(f'<p class="outcome-fail">no scene page: {h.esc(problem)}</p>')
    return f'<tr class="detail" data-for="{rid}" hidden><td colspan="{width}">{grid}{"".join(text)}</td></tr>'
