"""Scenario suites: named, seeded collections of scenes with a manifest of content hashes.

A suite directory holds ``manifest.json`` and ``scenes/<id>.mcap``. The manifest records the
generator version, the seeds, every scene's id, type, content hash and file sha256, and every
rejected attempt, so a suite can be regenerated and checked byte for byte.

``mini`` ships in the repository (``scenarios/data/mini``); the others are generated on demand
into ``$METIS_EVAL_DATA`` (default ``./generated/scenarios``).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from scenarios.types import DRIVING_TYPES, WALKING_TYPES, ScenarioType

if TYPE_CHECKING:
    from scenarios.scenario import Scenario

# The MCAP reader and writer (numpy, mcap, protobuf) and the process pool are imported where
# scenes are read, written or generated: listing suites and reading manifests (`metis-eval
# scenarios list`) needs none of them.

SHIPPED_ROOT = Path(__file__).parent / "data"
MAX_ATTEMPTS = 60
BASE_STRIDE = 7
_T = ScenarioType


@dataclasses.dataclass(frozen=True)
class SuiteSpec:
    """How a suite is made.

    Attributes:
        name: Suite name.
        num_scenes: Default number of scenes.
        seed: Base seed; scene ``i``, attempt ``a`` uses ``seed * 10_000_000 + i * 100 + a``.
        types: Scene types, cycled over scene indices.
        description: One line for ``scenarios list``.
        protocol: How NAVSIM scores the split this suite stands for, the default of every run on
            it: ``one-stage`` (navtest: ``run_pdm_score_one_stage.py``) or ``two-stage`` (navhard:
            ``run_pdm_score.py``). Pseudo mode only; closed loop always drives two stages.
        traffic: The default traffic: ``log`` (NAVSIM's one-stage default, non-reactive) or
            ``navsim-idm`` (NAVSIM's reactive IDM, which its two-stage script uses in both stages).
        towns: CARLA towns the scenes are made on (empty: the synthetic highway-env families).
            Scene ``i`` takes the ``i // len(types)``-th town, in turn, of those that have its type.
        task: ``drive`` or ``walk`` (urban navigation: CityWalker-style samples and metrics).
        base_suite: A walking suite's scenes are made on this town suite's scenes (its maps,
            vehicles and lights); attempt ``a`` of scene ``i`` uses base scene
            ``(i + a * BASE_STRIDE) % base_scenes``, so a base that cannot host the type is
            left for the next.
        base_scenes: How many of the base suite's first scenes a walking suite draws on.
    """

    name: str
    num_scenes: int
    seed: int
    types: tuple[ScenarioType, ...]
    description: str
    protocol: str = "two-stage"
    traffic: str = "log"
    towns: tuple[str, ...] = ()
    task: str = "drive"
    base_suite: str = ""
    base_scenes: int = 0

    def base_index(self, index: int, attempt: int) -> int:
        """The base scene of an attempt at walking scene ``index``."""
        return (index + attempt * BASE_STRIDE) % self.base_scenes

    def scene_town(self, index: int) -> str | None:
        """The town of scene ``index`` (None for synthetic suites)."""
        if not self.towns:
            return None
        from scenarios.maps.features import towns_with

        able = towns_with(self.scene_type(index), self.towns)
        if not able:
            raise ValueError(f"suite {self.name}: no town of {self.towns} has {self.scene_type(index).value} scenes")
        return able[(index // len(self.types)) % len(able)]

    def scene_type(self, index: int) -> ScenarioType:
        """Type of scene ``index``."""
        return self.types[index % len(self.types)]

    def scene_seed(self, index: int, attempt: int) -> int:
        """Seed of an attempt; suites' seed ranges never overlap."""
        return self.seed * 10_000_000 + index * 100 + attempt

    def scene_id(self, index: int) -> str:
        """Stable scene id."""
        return f"{self.name}-{index:05d}-{self.scene_type(index).value}"


ALL_TYPES = DRIVING_TYPES  # every driving type; walking suites list their own
TOWN_TYPES = (
    _T.FOLLOWING,
    _T.LANE_CHANGE,
    _T.CUT_IN,
    _T.RIGHT_TURN,
    _T.UNPROTECTED_LEFT_TURN,
    _T.CROSSING,
    _T.ROUNDABOUT,
)
TRAIN_TOWNS = ("Town01", "Town02", "Town03", "Town04", "Town07")
TEST_TOWNS = ("Town05", "Town10HD")  # never in town-train, as the CARLA leaderboard holds towns out
HARD_TYPES = (_T.CUT_IN, _T.HARD_BRAKE_AHEAD, _T.STOPPED_OBSTACLE, _T.UNPROTECTED_LEFT_TURN, _T.MERGE, _T.CROSSING)

SUITES: dict[str, SuiteSpec] = {
    spec.name: spec
    for spec in (
        SuiteSpec(
            "mini",
            24,
            1,
            ALL_TYPES + (_T.FOLLOWING, _T.LANE_CHANGE, _T.UNPROTECTED_LEFT_TURN, _T.CROSSING),
            "24 scenes, every type at least twice; ships with the repository",
            # Two-stage with log replay: it exercises both stages on the shipped scenes, and it is
            # how NAVSIM's own fixtures for these scenes were scored (tests/fixtures/navsim).
            protocol="two-stage",
            traffic="log",
        ),
        # Scored like navtest if scored at all: NAVSIM's navtrain is a training split.
        SuiteSpec("navtrain", 2000, 2, ALL_TYPES, "training scenes, all types", protocol="one-stage"),
        SuiteSpec(
            "navtest", 500, 3, ALL_TYPES, "test scenes, all types, seeds disjoint from navtrain", protocol="one-stage"
        ),
        SuiteSpec(
            "navhard",
            200,
            4,
            HARD_TYPES,
            "safety-critical types with their stage-2 variants",
            protocol="two-stage",
            traffic="navsim-idm",
        ),
        SuiteSpec(
            "town-mini",
            24,
            5,
            TOWN_TYPES + (_T.RIGHT_TURN,),
            "24 scenes on Town01, Town03 and Town10HD (CARLA's OpenDRIVE maps); ships with the repository",
            towns=("Town01", "Town03", "Town10HD"),
        ),
        SuiteSpec(
            "town-train",
            1000,
            6,
            TOWN_TYPES,
            f"town training scenes on {', '.join(TRAIN_TOWNS)}",
            protocol="one-stage",
            towns=TRAIN_TOWNS,
        ),
        SuiteSpec(
            "town-test",
            200,
            7,
            tuple(t for t in TOWN_TYPES if t is not _T.ROUNDABOUT),
            f"town test scenes on {', '.join(TEST_TOWNS)}, towns town-train never sees (no roundabout there)",
            protocol="one-stage",
            towns=TEST_TOWNS,
        ),
        SuiteSpec(
            "citywalk-mini",
            30,
            8,
            WALKING_TYPES,
            "30 walks on town-mini's scenes (urban navigation, CityWalker-style); ships with the repository",
            task="walk",
            base_suite="town-mini",
            base_scenes=24,
        ),
        SuiteSpec(
            "citywalk-train",
            400,
            9,
            WALKING_TYPES,
            "walking training scenes on town-train's first 200 scenes (generate those first: --num 200)",
            task="walk",
            base_suite="town-train",
            base_scenes=200,
        ),
        SuiteSpec(
            "citywalk-test",
            200,
            10,
            WALKING_TYPES,
            "walking test scenes on town-test's first 100 scenes: towns citywalk-train never sees",
            task="walk",
            base_suite="town-test",
            base_scenes=100,
        ),
    )
}


def suite_defaults(name: str, root: str | os.PathLike | None = None) -> tuple[str, str]:
    """(protocol, traffic) a run on suite ``name`` gets unless it says otherwise.

    An imported suite's manifest names its own (NAVSIM's navtest defaults: one stage, log
    replay); any other suite made outside this registry gets two-stage with log replay.
    """
    spec = SUITES.get(name)
    if spec is not None:
        return spec.protocol, spec.traffic
    try:
        manifest = json.loads((suite_dir(name, root) / "manifest.json").read_text())
    except (OSError, ValueError):
        return "two-stage", "log"
    return str(manifest.get("protocol", "two-stage")), str(manifest.get("traffic", "log"))


def suite_task(name: str) -> str:
    """``drive`` or ``walk`` for a suite name (a suite outside the registry drives)."""
    spec = SUITES.get(name)
    return spec.task if spec is not None else "drive"


def imported_suites(root: str | os.PathLike | None = None) -> list[str]:
    """Names of the imported suites (manifests with a ``source``) under ``root`` (default: the data root)."""
    folder = Path(root) if root is not None else data_root()
    found = []
    for manifest in sorted(folder.glob("*/manifest.json")):
        try:
            if "source" in json.loads(manifest.read_text()):
                found.append(manifest.parent.name)
        except (OSError, ValueError):
            continue
    return found


def suite_spec(name: str) -> SuiteSpec:
    """The spec of a named suite.

    Raises:
        KeyError: For an unknown name, with the closest known names.
    """
    if name not in SUITES:
        close = difflib.get_close_matches(name, list(SUITES), n=3)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise KeyError(f"unknown suite {name!r}{hint} Known suites: {', '.join(SUITES)}")
    return SUITES[name]


def data_root() -> Path:
    """Where generated suites live: ``$METIS_EVAL_DATA`` or ``./generated/scenarios``."""
    return Path(os.environ.get("METIS_EVAL_DATA", "generated/scenarios"))


def suite_dir(name: str, root: str | os.PathLike | None = None) -> Path:
    """Directory of a suite: an explicit root, else the shipped copy, else the generated one."""
    if root is not None:
        return Path(root) / name
    shipped = SHIPPED_ROOT / name
    if (shipped / "manifest.json").exists():
        return shipped
    return data_root() / name


# ---- generation --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SceneRecord:
    """A manifest row."""

    index: int
    id: str
    type: str
    family: str
    seed: int
    attempts: int
    file: str
    content_hash: str
    file_sha256: str
    bytes: int
    num_agents: int
    num_variants: int
    tag: str
    rejected: tuple[tuple[int, tuple[str, ...]], ...]


def _attempt(spec: SuiteSpec, index: int, attempt: int, seed: int) -> tuple[Scenario, str]:
    """One attempt at scene ``index``: the scenario and its tag, or SceneRejected / WalkRejected."""
    # Imported here: the generator pulls in highway-env (over a second), and listing or loading
    # suites (`metis-eval scenarios list`, every scoring run) never generates.
    from scenarios.generation.generate import generate_scene

    if spec.task == "walk":
        from scenarios.walking.scenes import generate_walk_scene

        base_suite = load_suite(spec.base_suite)
        base_id = base_suite.scene_ids[spec.base_index(index, attempt)]
        scenario = generate_walk_scene(spec.scene_type(index), seed, spec.scene_id(index), base_suite.load(base_id))
        return scenario, f"on {base_id}"
    made = generate_scene(spec.scene_type(index), seed, spec.scene_id(index), town=spec.scene_town(index))
    return made.scenario, made.tag


def _generate_one(spec: SuiteSpec, index: int, out: Path) -> SceneRecord:
    from scenarios.generation.generate import SceneRejected
    from scenarios.mcap_io import write_scenario
    from scenarios.walking.scenes import WalkRejected

    rejected = []
    for attempt in range(MAX_ATTEMPTS):
        seed = spec.scene_seed(index, attempt)
        try:
            scenario, tag = _attempt(spec, index, attempt, seed)
        except (SceneRejected, WalkRejected) as err:
            rejected.append((seed, tuple(err.problems)))
            continue
        path = write_scenario(scenario, out / "scenes" / f"{scenario.id}.mcap")
        data = path.read_bytes()
        return SceneRecord(
            index=index,
            id=scenario.id,
            type=scenario.scenario_type.value,
            family=scenario.family,
            seed=seed,
            attempts=attempt + 1,
            file=f"scenes/{path.name}",
            content_hash=scenario.content_hash,
            file_sha256=hashlib.sha256(data).hexdigest(),
            bytes=len(data),
            num_agents=scenario.tracks.num_agents,
            num_variants=len(scenario.variants),
            tag=tag,
            rejected=tuple(rejected),
        )
    raise RuntimeError(
        f"scene {spec.scene_id(index)}: every one of {MAX_ATTEMPTS} seeds failed its self-checks; "
        f"last: {rejected[-1][1]}"
    )


def _check_base(spec: SuiteSpec) -> None:
    """A walking suite's base suite must be there, with at least the scenes it draws on.

    Raises:
        FileNotFoundError: naming the command that makes the base.
    """
    command = f"metis-eval scenarios generate --suite {spec.base_suite} --num {spec.base_scenes}"
    try:
        base = load_suite(spec.base_suite)
    except FileNotFoundError:
        raise FileNotFoundError(
            f"suite {spec.name} is made on {spec.base_suite}; generate it first: {command}"
        ) from None
    if len(base.scene_ids) < spec.base_scenes:
        raise FileNotFoundError(
            f"suite {spec.name} draws on the first {spec.base_scenes} scenes of {spec.base_suite}, "
            f"which has {len(base.scene_ids)} at {base.root}; generate them: {command}"
        )


def _pin_threads() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"


MAX_SCENES = 100_000
"""The most scenes one generated suite holds: scene ``i`` is seeded ``seed * 10_000_000 + i * 100
+ attempt`` and named with a five-digit index, so past 100000 a suite's seeds run into the next
base seed's and its ids stop sorting in scene order (``scenarios generate --num`` says so too)."""


def generate_suite(
    name: str,
    *,
    num_scenes: int | None = None,
    seed: int | None = None,
    out: str | os.PathLike | None = None,
    workers: int = 1,
    progress: Callable[[SceneRecord], None] | None = None,
) -> Path:
    """Generate a suite and write its scenes and manifest.

    The output depends only on the suite, the number of scenes, the seed and the generator
    version, never on ``workers``: every scene is seeded on its own.

    Returns:
        The manifest path.
    """
    if num_scenes is not None and not (isinstance(num_scenes, int) and 1 <= num_scenes <= MAX_SCENES):
        raise ValueError(f"num_scenes: expected an integer from 1 to {MAX_SCENES}, found {num_scenes!r}")
    spec = suite_spec(name)
    spec = dataclasses.replace(spec, num_scenes=num_scenes or spec.num_scenes, seed=spec.seed if seed is None else seed)
    if spec.task == "walk":
        _check_base(spec)
    root = Path(out) / name if out is not None else data_root() / name
    (root / "scenes").mkdir(parents=True, exist_ok=True)
    records: list[SceneRecord] = []
    if workers <= 1:
        for index in range(spec.num_scenes):
            records.append(_generate_one(spec, index, root))
            if progress:
                progress(records[-1])
    else:
        import concurrent.futures
        import multiprocessing

        context = multiprocessing.get_context("spawn")  # fork in a threaded parent can deadlock its child
        with concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, initializer=_pin_threads, mp_context=context
        ) as pool:
            futures = [pool.submit(_generate_one, spec, index, root) for index in range(spec.num_scenes)]
            for future in concurrent.futures.as_completed(futures):
                records.append(future.result())
                if progress:
                    progress(records[-1])
    records.sort(key=lambda r: r.index)
    return write_manifest(spec, records, root)


def write_manifest(spec: SuiteSpec, records: list[SceneRecord], root: Path) -> Path:
    """Write ``manifest.json`` (deterministic: no timestamps, sorted rows)."""
    from scenarios.generation.generate import GENERATOR_VERSION
    from scenarios.mcap_io import FORMAT_VERSION

    manifest = {
        "suite": spec.name,
        "description": spec.description,
        "generator_version": GENERATOR_VERSION,
        "format_version": FORMAT_VERSION,
        "seed": spec.seed,
        "num_scenes": len(records),
        "rejected_attempts": sum(len(r.rejected) for r in records),
        "scenes": [
            {**dataclasses.asdict(r), "rejected": [{"seed": s, "problems": list(p)} for s, p in r.rejected]}
            for r in records
        ],
    }
    path = root / "manifest.json"
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return path


# ---- loading -----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Suite:
    """A suite on disk.

    Attributes:
        name: Suite name.
        root: Its directory.
        manifest: The parsed manifest.
    """

    name: str
    root: Path
    manifest: dict

    @property
    def scene_ids(self) -> list[str]:
        """Scene ids in manifest order."""
        return [row["id"] for row in self.manifest["scenes"]]

    def row(self, scene_id: str) -> dict:
        """The manifest row of a scene.

        Raises:
            KeyError: Naming close ids if the scene is not in the suite.
        """
        for row in self.manifest["scenes"]:
            if row["id"] == scene_id:
                return row
        close = difflib.get_close_matches(scene_id, self.scene_ids, n=3)
        raise KeyError(f"no scene {scene_id!r} in suite {self.name!r}; did you mean {close}?")

    def path(self, scene_id: str) -> Path:
        """File of a scene."""
        return self.root / self.row(scene_id)["file"]

    def load(self, scene_id: str) -> Scenario:
        """Read a scene and check it against its manifest row: its id, its type and its content hash.

        Raises:
            ValueError: Naming the file, the field, the manifest's value and the file's, if the
                scene the file holds is not the one its manifest row describes.
        """
        from scenarios.mcap_io import read_scenario

        path = self.path(scene_id)
        scenario = read_scenario(path)
        self._check_against_row(path, self.row(scene_id), scenario)
        return scenario

    def _check_against_row(self, path: Path, row: dict, scenario: Scenario) -> None:
        """Raise if ``scenario`` (read from ``path``) contradicts its manifest ``row``.

        The id is checked first: a run keys its rows by the scene's own id, so a scene filed
        under another id would be a row nobody asked for. A row without a ``type`` (older
        manifests) is not checked for one.
        """
        found = {"id": scenario.id, "type": scenario.scenario_type.value, "content_hash": scenario.content_hash}
        for field, value in found.items():
            if field not in row or str(row[field]) == value:
                continue
            raise ValueError(
                f"{path}: field {field!r} contradicts {self.root / 'manifest.json'}: "
                f"the manifest says {row[field]!r}, the file holds {value!r}"
            )

    def without_lane_graph(self, scene_ids: list[str] | None = None) -> list[str]:
        """Scenes whose map has no lane connectivity at all (imported logs only; the manifest says so)."""
        wanted = set(self.scene_ids if scene_ids is None else scene_ids)
        return [row["id"] for row in self.manifest["scenes"] if row["id"] in wanted and not row.get("lane_graph", True)]

    def scenarios(self) -> Iterator[Scenario]:
        """Every scene, in manifest order."""
        for scene_id in self.scene_ids:
            yield self.load(scene_id)


def load_suite(name: str, root: str | os.PathLike | None = None) -> Suite:
    """Open a suite by name (see :func:`suite_dir` for where it is looked up).

    Raises:
        FileNotFoundError: If the suite has not been generated, with the command that makes it.
    """
    directory = suite_dir(name, root)
    manifest_path = directory / "manifest.json"
    if not manifest_path.exists():
        if name in SUITES:
            raise FileNotFoundError(
                f"suite {name!r} not found at {directory}; "
                f"generate it with: metis-eval scenarios generate --suite {name}"
            )
        suite_spec(name)  # raises with suggestions
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{manifest_path}: not valid JSON ({err})") from None
    for key in ("suite", "scenes", "generator_version"):
        if key not in manifest:
            raise ValueError(f"{manifest_path}: missing field {key!r}")
    return Suite(name=name, root=directory, manifest=manifest)


def find_scene(scene_id: str, root: str | os.PathLike | None = None) -> tuple[Suite, str]:
    """The suite holding ``scene_id`` (its prefix names the suite: ``<suite>-<index>-<type>``)."""
    # Suite names may hold dashes (town-mini): the prefix is what precedes the 5-digit index.
    parts = scene_id.split("-")
    at = next((i for i, p in enumerate(parts) if i and len(p) == 5 and p.isdigit()), 1)
    suite_name = "-".join(parts[:at])
    suite = load_suite(suite_name, root)
    suite.row(scene_id)
    return suite, scene_id
