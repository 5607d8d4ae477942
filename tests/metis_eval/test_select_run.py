"""metis_eval.runs.store.select_run: the one run a folder (or DIR#HASH) names, never creating a store."""

import pytest

from metis_eval.runs.store import ResultStore, select_run


@pytest.fixture
def both_modes(tmp_path):
    with ResultStore(tmp_path / "entry") as store:
        store.register("aaa111", {"mode": "pseudo", "num_scenes": 3})
        store.register("bbb222", {"mode": "closed-loop", "num_scenes": None})
    return str(tmp_path / "entry")


def test_mode_or_hash_prefix_picks_one_run(both_modes):
    assert select_run(both_modes, "closed-loop")[1:] == ("bbb222", {"mode": "closed-loop", "num_scenes": None})
    assert select_run(f"{both_modes}#aaa")[1] == "aaa111"


def test_an_ambiguous_folder_lists_its_runs(both_modes):
    with pytest.raises(LookupError, match=r"found 2 among: aaa111 \(pseudo, 3 scenes\), bbb222 \(closed-loop, all"):
        select_run(both_modes)


def test_a_folder_without_a_store_is_named_and_left_alone(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nothing: no results\.sqlite"):
        select_run(str(tmp_path / "nothing"))
    assert not (tmp_path / "nothing").exists()
