"""``metis-eval scenarios``: generate, list and show scenario suites.

Neither ``scenarios`` nor rich is imported at the top: the ``scenarios`` package pulls in
numpy, and rich's import is a third of ``scenarios list``'s time (its tables are plain text,
:mod:`metis_eval.cli.plain`). ``scenarios.suites`` (manifests, paths) is imported inside every
command, rich in the commands that draw with it, and the generator, the scorer and the plotting
code only inside the commands that use them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from metis_eval.cli.errors import (
    FormatOption,
    check_out_file,
    console,
    error_line,
    fail,
    message_of,
    one_of,
    print_json,
)
from metis_eval.cli.plain import columns

if TYPE_CHECKING:
    from rich.text import Text

    from scenarios.suites import Suite

app = typer.Typer(help="Generate, list and inspect scenario suites.", no_args_is_help=True)

MAX_GENERATED_SCENES = 100_000  # scenarios.suites.MAX_SCENES, not imported here (--help stays light)
"""The most scenes ``scenarios generate --num`` makes for one suite (a test holds it equal to the library's).

Scene ``i`` of a suite is seeded ``seed * 10_000_000 + i * 100 + attempt`` and named with a
five-digit index (``mini-00003-cut_in``): past 100000 scenes one suite's seeds run into the next
base seed's, and its ids stop sorting in scene order. The largest registered suite is far below.
"""


def _cells(*values: object) -> list[Text]:
    """Table cells from data (names, ids, descriptions): plain text, never parsed as markup."""
    from rich.text import Text

    return [Text(str(v)) for v in values]


@app.command()
def generate(
    suite: Annotated[str, typer.Option(help="Suite: mini, navtest, navhard, town-mini, town-test, ...")],
    num: Annotated[
        int | None, typer.Option(min=1, max=MAX_GENERATED_SCENES, help="Number of scenes (default: the suite's).")
    ] = None,
    seed: Annotated[int | None, typer.Option(help="Base seed (default: the suite's).")] = None,
    out: Annotated[
        Path | None, typer.Option(help="Root directory (default: $METIS_EVAL_DATA or ./generated/scenarios).")
    ] = None,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 1,
) -> None:
    """Generate a suite: scenes as MCAP files plus manifest.json, with a progress bar."""
    from rich.markup import escape
    from rich.text import Text

    from scenarios import suites

    try:
        spec = suites.suite_spec(suite)
    except KeyError as err:
        fail(message_of(err))  # it names the suite and the known ones
    total = num or spec.num_scenes
    with _progress(remaining=True) as bar:
        task = bar.add_task(escape(f"generating {suite}"), total=total)
        manifest = suites.generate_suite(
            suite, num_scenes=total, seed=seed, out=out, workers=workers, progress=lambda record: bar.advance(task)
        )
    data = json.loads(manifest.read_text())
    console().print(
        Text.assemble(
            (f"wrote {data['num_scenes']} scenes", "green"),
            f" to {manifest.parent} ({sum(r['bytes'] for r in data['scenes']) / 1e6:.1f} MB); "
            f"{data['rejected_attempts']} attempts failed their self-checks and were regenerated with the next seed",
        )
    )


@app.command("import")
def import_(
    path: Annotated[Path, typer.Argument(help="A log file or a folder of logs in --format's layout.")],
    suite: Annotated[str, typer.Option(help="Name of the suite to write (it must not shadow a registered suite).")],
    format: Annotated[str, typer.Option("--format", help="py123d, av2-forecasting, scenarionet or openscene.")],
    maps: Annotated[Path | None, typer.Option(help="Maps folder (openscene: nuPlan's maps root).")] = None,
    workers: Annotated[int, typer.Option(min=1, max=64, help="Worker processes.")] = 1,
    limit: Annotated[int | None, typer.Option(min=1, help="Import only the first N logs (sorted).")] = None,
    stride: Annotated[float, typer.Option(help="Seconds between consecutive scenes' t0.")] = 4.0,
    stages: Annotated[int, typer.Option(help="2: only scenes with the 8 s two stages need; 1: also 4 s ones.")] = 2,
    convert: Annotated[
        str | None, typer.Option(help="py123d only: first convert PATH from this dataset's own layout (av2-sensor).")
    ] = None,
    py123d_root: Annotated[
        Path | None, typer.Option(help="Where --convert writes py123d's logs (default: <out>/<suite>.py123d).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Root directory (default: $METIS_EVAL_DATA or ./generated/scenarios).")
    ] = None,
) -> None:
    """Import real driving logs as a suite: one scene per token, MCAP scenario logs, a manifest, a progress bar.

    Every file that cannot be imported is named with its reason (and kept in the manifest); the
    others import all the same.
    """
    from scenarios import suites
    from scenarios.importers import FORMATS
    from scenarios.importers.convert import ImportOptions
    from scenarios.importers.suite import check_suite_name, import_suite

    if format not in FORMATS:
        fail(f"--format {format}: expected {one_of(list(FORMATS))}")
    try:
        check_suite_name(suite)
        options = ImportOptions(stride=stride, stages=stages)
    except ValueError as err:
        fail(message_of(err))
    root = out if out is not None else suites.data_root()
    if convert is not None:
        path = _convert(format, convert, path, py123d_root or root / f"{suite}.py123d")
    with _ImportProgress(suite) as (on_start, on_done):
        try:
            manifest = import_suite(
                format,
                path,
                suite,
                maps=maps,
                options=options,
                workers=workers,
                limit=limit,
                out=root,
                progress=on_done,
                on_start=on_start,
            )
        except (FileNotFoundError, KeyError, ValueError) as err:
            fail(message_of(err))
    _print_import(manifest)


def _convert(format: str, dataset: str, path: Path, py123d_root: Path) -> Path:
    """Run py123d's conversion of ``path`` (the dataset's own layout) into ``py123d_root``."""
    from rich.text import Text

    if format != "py123d":
        fail(f"--convert {dataset}: only --format py123d converts first (the other formats are read as they are)")
    from scenarios.importers.py123d_logs import CONVERTIBLE, convert_dataset
    from scenarios.maps.opendrive import TownsUnavailable

    if dataset not in CONVERTIBLE:
        fail(
            f"--convert {dataset}: expected {one_of(list(CONVERTIBLE))} (others: run py123d-conversion, see the README)"
        )
    try:
        with console().status(Text(f"converting {path} with py123d into {py123d_root}")):
            failures = convert_dataset(dataset, path, py123d_root)
    except (TownsUnavailable, FileNotFoundError) as err:
        fail(message_of(err))
    for log, reason in failures:
        error_line(f"{path / log}: py123d could not convert it ({reason})")
    return py123d_root


def _progress(remaining: bool = False):
    """A progress bar on the CLI's stderr console: description, bar, done of total, time (and time left)."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
    return Progress(*columns, *([TimeRemainingColumn()] if remaining else []), console=console())


class _ImportProgress:
    """A progress bar over the files of an import; each failed file prints one line above it."""

    def __init__(self, suite: str) -> None:
        self.bar = _progress()
        self.suite = suite
        self.task = None

    def __enter__(self):
        self.bar.__enter__()
        return self._start, self._done

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)

    def _start(self, total: int) -> None:
        from rich.markup import escape

        self.task = self.bar.add_task(escape(f"importing {self.suite}"), total=total)

    def _done(self, result) -> None:
        if result.failure:
            error_line(f"{result.file}: {result.failure}")
        self.bar.advance(self.task)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _print_import(manifest_path: Path) -> None:
    from rich.text import Text

    data = json.loads(manifest_path.read_text())
    source = data["source"]
    two = sum(1 for row in data["scenes"] if row["stages"] == 2)
    logs = _count(source["files"], f"{source['format']} log")
    console().print(
        Text.assemble(
            (f"wrote {_count(data['num_scenes'], 'scene')}", "green"),
            f" ({two} with two stages) from {source['imported']} of {logs} to {manifest_path.parent}",
        )
    )
    if source["failed"]:
        failed = _count(len(source["failed"]), "file")
        console().print(Text(f"{failed} could not be imported; each is named above and in the manifest"))
    if data["num_scenes"] == 0:
        fail("no scene was imported", code=1)


def _warm_chunk(suite: str, root: str | None, scene_ids: list[str], protocol: str, traffic: str, lqr: str) -> int:
    """Warm the reference cache for some scenes of a suite (runs in a worker process)."""
    from metrics.cache import warm
    from metrics.options import ScoringOptions
    from scenarios import suites

    loaded = suites.load_suite(suite, root)
    options = ScoringOptions.for_traffic(traffic, lqr=lqr)
    return sum(warm(loaded.load(scene_id), protocol, options) for scene_id in scene_ids)


@app.command()
def cache(
    suite: Annotated[str, typer.Option(help="Suite to build references for.")],
    root: Annotated[Path | None, typer.Option(help="Root directory holding generated suites.")] = None,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 1,
    protocol: Annotated[str | None, typer.Option(help="one-stage or two-stage (default: the suite's).")] = None,
    traffic: Annotated[str | None, typer.Option(help="log, navsim-idm or reactive (default: the suite's).")] = None,
    lqr: Annotated[str, typer.Option(help="Tracker velocity fit: navsim or corrected.")] = "navsim",
    num_scenes: Annotated[
        int | None, typer.Option(min=1, help="Only the suite's first N scenes (those score --num-scenes N runs).")
    ] = None,
) -> None:
    """Build the reference cache (NAVSIM's metric cache) of a suite ahead of scoring, with a progress bar.

    Every scene (or the first ``--num-scenes``) gets the references of its protocol's frames and
    of a closed-loop stage 1, under $METIS_EVAL_CACHE (else $METIS_EVAL_DATA/cache, else the user
    cache directory). Entries that are already valid are kept; damaged or stale ones are rebuilt.
    """
    import concurrent.futures
    import multiprocessing

    from rich.markup import escape
    from rich.text import Text

    from metrics.cache import cache_root
    from metrics.protocols import PROTOCOLS
    from metrics.traffic import TRAFFIC_MODES
    from scenarios import suites

    if protocol is not None and protocol not in PROTOCOLS:
        fail(f"--protocol {protocol}: expected {one_of(PROTOCOLS)}")
    if traffic is not None and traffic not in TRAFFIC_MODES:
        fail(f"--traffic {traffic}: expected {one_of(TRAFFIC_MODES)}")
    default_protocol, default_traffic = suites.suite_defaults(suite)
    try:
        loaded = suites.load_suite(suite, root)
    except (FileNotFoundError, KeyError, ValueError) as err:
        fail(message_of(err))
    args = (suite, str(root) if root else None, protocol or default_protocol, traffic or default_traffic, lqr)
    ids = loaded.scene_ids[:num_scenes] if num_scenes else loaded.scene_ids
    chunks = [ids[i : i + 8] for i in range(0, len(ids), 8)]
    entries = 0
    with _progress() as bar:
        task = bar.add_task(escape(f"references for {suite}"), total=len(ids))
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
            futures = {pool.submit(_warm_chunk, args[0], args[1], chunk, *args[2:]): len(chunk) for chunk in chunks}
            for done in concurrent.futures.as_completed(futures):
                entries += done.result()
                bar.advance(task, futures[done])
    console().print(
        Text.assemble((f"{entries} references ready", "green"), f" for {len(ids)} scenes in {cache_root()}")
    )


@app.command("list")
def list_(
    suite: Annotated[str | None, typer.Option(help="List one suite's scenes (default: list the suites).")] = None,
    root: Annotated[Path | None, typer.Option(help="Root directory holding generated suites.")] = None,
    format: FormatOption = "table",
) -> None:
    """List suites, or the scenes of one suite (id, type, family, agents, variants)."""
    from scenarios import suites

    if suite is None:
        rows = [_suite_row(name, root) for name in suites.SUITES]
        rows += [_imported_row(name, root) for name in suites.imported_suites(root)]
        if format == "json":
            print_json(rows)
            return
        header = ("suite", "scenes", "available", "default protocol", "default traffic", "description")
        keys = ("suite", "num_scenes", "available", "protocol", "traffic", "description")
        shown = [[("yes" if row[k] else "no") if k == "available" else row[k] for k in keys] for row in rows]
        typer.echo(columns(header, shown))
        return
    loaded = _load(suite, root)
    scenes = [
        {k: row[k] for k in ("id", "type", "family", "seed", "num_agents", "num_variants", "content_hash")}
        | {"file": str(loaded.root / row["file"])}
        for row in loaded.manifest["scenes"]
    ]
    if format == "json":
        print_json(scenes)
        return
    keys = ("id", "type", "family", "num_agents", "num_variants")
    shown = [[*(row[k] for k in keys), row["content_hash"][:12]] for row in scenes]
    header = ("id", "type", "family", "agents", "variants", "hash")
    typer.echo(columns(header, shown, title=f"{suite} ({len(scenes)} scenes)"))


def _suite_row(name: str, root: Path | None) -> dict:
    from scenarios import suites

    spec = suites.SUITES[name]
    available = (suites.suite_dir(name, root) / "manifest.json").exists()
    return {
        "suite": name,
        "num_scenes": spec.num_scenes,
        "available": available,
        "protocol": spec.protocol,
        "traffic": spec.traffic,
        "description": spec.description,
    }


def _imported_row(name: str, root: Path | None) -> dict:
    from scenarios import suites

    manifest = suites.load_suite(name, root if root is not None else suites.data_root()).manifest
    return {
        "suite": name,
        "num_scenes": manifest["num_scenes"],
        "available": True,
        "protocol": manifest.get("protocol", "one-stage"),
        "traffic": manifest.get("traffic", "log"),
        "description": f"imported: {manifest['description']}",
    }


def _load(suite: str, root: Path | None) -> Suite:
    from scenarios import suites

    try:
        return suites.load_suite(suite, root)
    except KeyError as err:
        fail(message_of(err))  # it names the suite and the known ones
    except (FileNotFoundError, ValueError) as err:
        fail(str(err))


@app.command()
def show(
    scene_id: Annotated[
        str, typer.Argument(help="Scene id, e.g. mini-00003-cut_in, or a path to a scenario .mcap file.")
    ],
    png: Annotated[Path | None, typer.Option(help="Also draw the map, tracks and route to this PNG.")] = None,
    root: Annotated[Path | None, typer.Option(help="Root directory holding generated suites.")] = None,
    format: FormatOption = "table",
) -> None:
    """Summarise one scene; optionally draw it."""
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    from scenarios import suites
    from scenarios.mcap_io import read_scenario
    from scenarios.mcap_util import McapFileError

    if png is not None:
        check_out_file(png, f"--png {png}")  # before anything is read or printed
    try:
        if scene_id.endswith(".mcap"):
            scenario = read_scenario(scene_id)
        else:
            suite, _ = suites.find_scene(scene_id, root)
            scenario = suite.load(scene_id)
    except (KeyError, FileNotFoundError, ValueError, McapFileError) as err:
        fail(message_of(err))
    summary = scene_summary(scenario)
    if format == "json":
        print_json(summary)
    else:
        table = Table("field", "value", title=Text(str(scenario.id)), show_header=False)
        for key, value in summary.items():
            table.add_row(*_cells(key, value))
        Console().print(table)
    if png is not None:
        console().print(Text(f"wrote {_plot(scenario, png)}"))


def _plot(scenario, png: Path) -> Path:
    """Draw ``scenario`` to ``png``; a picture that cannot be written is one error line naming it."""
    from scenarios.plotting import plot_scenario

    try:
        return plot_scenario(scenario, png)
    except OSError as err:  # checked writable above, but the disk may fill or the folder change
        fail(f"--png {png}: could not be written ({err.strerror or err})")
    except ValueError as err:  # matplotlib: an extension it has no format for
        fail(f"--png {png}: {err}")


def scene_summary(scenario) -> dict:
    """The facts ``scenarios show`` prints."""
    ego = scenario.current_ego_state
    return {
        "id": scenario.id,
        "type": scenario.scenario_type.value,
        "family": scenario.family,
        "kind": scenario.kind.value,
        "seed": scenario.seed,
        "generator_version": scenario.generator_version,
        "steps": scenario.num_steps,
        "duration_s": round((scenario.num_steps - 1) * scenario.dt, 1),
        "current_time_index": scenario.current_index,
        "ego_speed_mps": round(float(ego[3]), 2),
        "instruction": scenario.instruction,
        "agents": scenario.tracks.num_agents,
        "lanes": len(scenario.roadmap.lanes),
        "light_groups": scenario.lights.num_groups,
        "route_lanes": len(scenario.route.lane_ids),
        "stage2_variants": len(scenario.variants),
        "content_hash": scenario.content_hash,
    }
