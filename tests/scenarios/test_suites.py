"""Suites: the shipped mini suite, manifests matching files, generation independent of workers."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import pytest

from scenarios import suites
from scenarios.types import DRIVING_TYPES


@pytest.fixture(scope="module")
def mini():
    return suites.load_suite("mini")


def test_mini_ships_with_every_type(mini):
    types = {row["type"] for row in mini.manifest["scenes"]}
    assert types == {t.value for t in DRIVING_TYPES}
    assert 20 <= len(mini.scene_ids) <= 30
    assert mini.root == suites.SHIPPED_ROOT / "mini"


def test_mini_manifest_hashes_match_the_files(mini):
    total = 0
    for row in mini.manifest["scenes"]:
        data = (mini.root / row["file"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == row["file_sha256"], row["id"]
        assert len(data) == row["bytes"]
        total += len(data)
    assert total < 8_000_000  # a few MB in all
    for scene_id in mini.scene_ids[:6]:
        assert mini.load(scene_id).content_hash == mini.row(scene_id)["content_hash"]


def test_mini_is_reproducible_from_its_manifest(tmp_path, mini):
    # Regenerate the first three scenes: identical bytes and manifest rows.
    suites.generate_suite("mini", num_scenes=3, out=tmp_path)
    fresh = json.loads((tmp_path / "mini" / "manifest.json").read_text())
    for row in fresh["scenes"]:
        shipped = mini.row(row["id"])
        assert row["file_sha256"] == shipped["file_sha256"]
        assert row["seed"] == shipped["seed"]


def test_generation_does_not_depend_on_workers(tmp_path):
    one = suites.generate_suite("navhard", num_scenes=3, out=tmp_path / "one", workers=1)
    two = suites.generate_suite("navhard", num_scenes=3, out=tmp_path / "two", workers=2)
    assert one.read_bytes() == two.read_bytes()


def test_suite_seeds_are_disjoint():
    ranges = {}
    for name, spec in suites.SUITES.items():
        ranges[name] = {spec.scene_seed(i, a) for i in range(spec.num_scenes) for a in (0, suites.MAX_ATTEMPTS - 1)}
    assert not ranges["navtrain"] & ranges["navtest"]
    assert not ranges["mini"] & ranges["navtest"]


def test_unknown_suite_suggests_a_name():
    with pytest.raises(KeyError, match="did you mean 'navtest'"):
        suites.suite_spec("navtset")


def test_missing_suite_says_how_to_make_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="metis-eval scenarios generate --suite navtest"):
        suites.load_suite("navtest", tmp_path)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "metis_eval", *args], capture_output=True, text=True, check=False)


def test_cli_lists_mini_as_json():
    result = _cli("scenarios", "list", "--suite", "mini", "--format", "json")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    assert len(rows) >= 20 and all({"id", "type"} <= set(row) for row in rows)
    assert {row["type"] for row in rows} == {t.value for t in DRIVING_TYPES}


def test_cli_show_writes_a_png(tmp_path, mini):
    png = tmp_path / "scene.png"
    result = _cli("scenarios", "show", mini.scene_ids[0], "--png", str(png), "--format", "json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["id"] == mini.scene_ids[0]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_errors_are_clear(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_text("nope")
    result = _cli("scenarios", "show", str(bad))
    assert result.returncode == 2 and "not an MCAP file" in result.stderr
    result = _cli("scenarios", "list", "--suite", "mnii")
    assert result.returncode != 0 and "did you mean 'mini'" in result.stderr
