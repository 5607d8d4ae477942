"""The real samples of ``../shared/data/real`` (CC BY-NC-SA, read in place): import, validate, score, replay.

Every sample imports through the CLI (Argoverse 2 sensor logs through py123d's conversion, the
motion-forecasting scenario, the ten nuScenes scenes in ScenarioNet's format), every scene
validates against its manifest, the logged human scores every scene in pseudo mode with its
per-scene EPDMS pinned (the check of the conversion: a changed rule moves these), and one scene
per dataset drives in closed loop, is recorded and re-scores exactly from its file. A fresh clone
has no ``../shared``: the module then skips, saying so.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app
from metis_eval.recording import read_recording, rescore
from metis_eval.runs.store import ResultStore, select_run
from scenarios.suites import load_suite

REAL = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "real"
pytestmark = [
    pytest.mark.skipif(not REAL.is_dir(), reason=f"the real samples are not here ({REAL} is absent)"),
    pytest.mark.slow,  # started first (tests/conftest.py)
]

IMPORTS = {  # suite -> (format, sample folder, extra options)
    "real-av2": ("py123d", "av2-sensor", ["--convert", "av2-sensor"]),
    "real-av2mf": ("av2-forecasting", "av2-motion-forecasting", []),
    "real-nuscenes": ("scenarionet", "scenarionet-nuscenes", []),
}
SCENES = {"real-av2": 8, "real-av2mf": 1, "real-nuscenes": 30}
HUMAN_PSEUDO = {  # the logged human's EPDMS per scene, pseudo one-stage (README: "Real logs")
    "real-av2-00000-logged": 0.797177,
    "real-av2-00001-logged": 0.866643,
    "real-av2-00002-logged": 0.955263,
    "real-av2-00003-logged": 1.0,
    "real-av2-00004-logged": 0.92251,
    "real-av2-00005-logged": 0.866298,
    "real-av2-00006-logged": 1.0,
    "real-av2-00007-logged": 0.932513,
    "real-av2mf-00000-logged": 1.0,
    "real-nuscenes-00000-logged": 0.972103,
    "real-nuscenes-00001-logged": 1.0,
    "real-nuscenes-00002-logged": 1.0,
    "real-nuscenes-00003-logged": 0.956856,
    "real-nuscenes-00004-logged": 1.0,
    "real-nuscenes-00005-logged": 0.953446,
    "real-nuscenes-00006-logged": 0.6875,
    "real-nuscenes-00007-logged": 1.0,
    "real-nuscenes-00008-logged": 1.0,
    "real-nuscenes-00009-logged": 0.938634,
    "real-nuscenes-00010-logged": 0.935119,
    "real-nuscenes-00011-logged": 0.935399,
    "real-nuscenes-00012-logged": 0.920801,
    "real-nuscenes-00013-logged": 0.770126,
    "real-nuscenes-00014-logged": 0.6875,
    "real-nuscenes-00015-logged": 0.973462,
    "real-nuscenes-00016-logged": 0.977929,
    "real-nuscenes-00017-logged": 0.973197,
    "real-nuscenes-00018-logged": 0.896793,
    "real-nuscenes-00019-logged": 1.0,
    "real-nuscenes-00020-logged": 0.926876,
    "real-nuscenes-00021-logged": 1.0,
    "real-nuscenes-00022-logged": 1.0,
    "real-nuscenes-00023-logged": 1.0,
    "real-nuscenes-00024-logged": 1.0,
    "real-nuscenes-00025-logged": 0.875,
    "real-nuscenes-00026-logged": 1.0,
    "real-nuscenes-00027-logged": 0.688855,
    "real-nuscenes-00028-logged": 0.691815,
    "real-nuscenes-00029-logged": 0.710326,
}


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    """Every sample imported into one root, as the README's recipe does."""
    pytest.importorskip("py123d")
    out = tmp_path_factory.mktemp("real")
    for suite, (fmt, folder, extra) in IMPORTS.items():
        args = ["scenarios", "import", str(REAL / folder), "--format", fmt, "--suite", suite, "--out", str(out)]
        # One worker: the import is the same whatever the workers (test_import_suite.py), and a
        # second one, under make test's two busy cores, cost 16 s more CPU for no shorter wall time.
        result = CliRunner().invoke(app, [*args, *extra, "--workers", "1"])
        assert result.exit_code == 0, result.output
    return out


def test_every_sample_imports_and_validates(root):
    for suite, count in SCENES.items():
        manifest = json.loads((root / suite / "manifest.json").read_text())
        assert manifest["source"]["failed"] == [], manifest["source"]["failed"]
        assert manifest["num_scenes"] == count and all(row["stages"] == 2 for row in manifest["scenes"])
        assert all(row["lane_graph"] for row in manifest["scenes"])
        loaded = load_suite(suite, root)
        for scene_id in loaded.scene_ids:
            scene = loaded.load(scene_id)  # the content hash matches the manifest's too
            scene.validate()
            # Moved by the log's first position: a viewer shows the scene near the origin (AV2's
            # city frames and nuPlan's UTM ones are kilometres out).
            assert float(np.abs(scene.ego.states[:, :2]).max()) < 1000.0, scene_id


def test_the_logged_human_scores_as_pinned(root, tmp_path):
    for suite in SCENES:
        out = CliRunner().invoke(
            app,
            [
                "score",
                "--agent",
                "human",
                "--suite",
                suite,
                "--root",
                str(root),
                "--mode",
                "pseudo",
                "--out",
                str(tmp_path / suite),
                "--no-record",
                "--format",
                "json",
            ],
        )
        assert out.exit_code == 0, out.output
        assert json.loads(out.stdout)["outcomes"]["scored"] == SCENES[suite]
        directory, config_hash, _ = select_run(str(tmp_path / suite), "pseudo")
        with ResultStore(directory) as store:
            for row in store.rows(config_hash):
                assert row.epdms == pytest.approx(HUMAN_PSEUDO[row.scene_id], abs=1e-6), row.scene_id


@pytest.mark.parametrize("suite", list(SCENES))
def test_closed_loop_recordings_replay_exactly(root, tmp_path, suite):
    out = CliRunner().invoke(
        app,
        [
            "score",
            "--agent",
            "pdm_closed",
            "--suite",
            suite,
            "--root",
            str(root),
            "--mode",
            "closed-loop",
            "--num-scenes",
            "1",
            "--out",
            str(tmp_path / "run"),
            "--format",
            "json",
        ],
    )
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["outcomes"]["scored"] == 1
    (recording,) = (tmp_path / "run" / "recordings").glob("*.mcap")
    assert rescore(read_recording(recording)).ok
