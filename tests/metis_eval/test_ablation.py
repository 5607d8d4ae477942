"""The ablation driver: its config, the quick run end to end (real training processes), resume, refusals."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from metis_eval.ablation import AblationError, load_ablation, run_ablation
from metis_eval.ablation.run import finished, train_command
from metis_eval.leaderboard import LeaderboardConfigError

pytestmark = pytest.mark.slow

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "ablation.toml"


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "ablation.toml"
    path.write_text(text)
    return path


def test_the_shipped_config_is_the_papers_seven_runs_one_factor_each():
    ablation = load_ablation(CONFIG)
    changes = [v.changes(ablation.default) for v in ablation.variants]
    assert len(ablation.variants) == 7 and changes[0] == []
    assert sorted(c[0] for c in changes[1:]) == sorted(
        ["mask", "mask", "video_loss_weight", "action_dim", "action_dim", "image_size"]
    )
    assert {v.mask for v in ablation.variants} == {"asymmetric", "joint", "isolated"}
    assert {v.action_dim for v in ablation.variants} == {None, 64, 256}
    assert ablation.score.steps == 10 and ablation.score.default_steps == (1, 2, 5)
    assert ablation.out == Path("runs/ablation") and ablation.cache_dir() == Path("generated/training")
    quick = load_ablation(CONFIG, quick=True)
    assert quick.train.suite == "mini" and quick.score.suites == ("mini",) and quick.out == Path("runs/ablation-quick")
    assert quick.cache_dir() == quick.out / "training-data"  # a quick run never writes into the repository's cache
    assert ablation.train.isolate and not quick.train.isolate  # the quick run trains in the calling process


def test_the_train_command_carries_the_budget_and_the_variant():
    ablation = load_ablation(CONFIG)
    joint, wide, large = ablation.variants[1], ablation.variants[5], ablation.variants[6]
    command = train_command(ablation, joint)
    assert command[1:4] == ["-m", "metis_eval", "train"]
    flags = dict(zip(command[4::2], command[5::2], strict=False))
    assert flags["--mask"] == "joint" and flags["--steps"] == "800" and flags["--num-scenes"] == "240"
    assert "--resume" in command and command[-1] == str(ablation.checkpoint_dir(joint))
    assert "--action-dim" in train_command(ablation, wide) and "--image-size" in train_command(ablation, large)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[[variants]]\nname = "a"\n[[variants]]\nname = "b"\n', r"variants\[1\].*expected exactly one factor.*none"),
        (
            '[[variants]]\nname = "a"\n[[variants]]\nname = "b"\nmask = "joint"\naction_dim = 64\n',
            r"variants\[1\].*found \['mask', 'action_dim'\]",
        ),
        ('[[variants]]\nname = "a"\nmask = "jiont"\n', r"variants\[0\]\.mask: expected one of"),
        ('[[variants]]\nname = "a"\nmsk = "joint"\n', r"variants\[0\]: unknown field 'msk'; did you mean 'mask'\?"),
        ('[train]\nsteps = "many"\n[[variants]]\nname = "a"\n', r"train\.steps: expected an integer, found 'many'"),
        ('[score]\nmodes = ["open"]\n[[variants]]\nname = "a"\n', r"score\.modes: expected 'pseudo' or 'closed-loop'"),
        ('[[variants]]\nname = "a"\n[[variants]]\nname = "A"\nmask = "joint"\n', r"repeats an earlier name"),
        ("name = 1\n", r"name: expected a string, found 1"),
        ('name = "x"\n', r"variants: expected at least one"),
    ],
)
def test_a_bad_config_names_the_file_and_the_field(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(LeaderboardConfigError, match=re.escape(str(path)) + ".*" + message):
        load_ablation(path)


def _without(table: str, column: str) -> list[list[str]]:
    """The markdown table's rows without one column."""
    rows = [line.split(" | ") for line in table.splitlines() if line.startswith("| ")]
    index = rows[0].index(column)
    return [row[:index] + row[index + 1 :] for row in rows]


def _cells(data: dict) -> dict[tuple[str, str], dict]:
    return {(c["entry"], c["mode"]): c for c in data["cells"]}


def test_the_quick_run_trains_scores_pairs_and_resumes_only_what_was_left(tmp_path):
    from typer.testing import CliRunner

    from metis_eval.cli.main import app

    # The first run through the command `make ablation` uses (with --quick), the second in Python.
    result = CliRunner().invoke(app, ["ablation", str(CONFIG), "--quick", "--out", str(tmp_path / "abl")])
    assert result.exit_code == 0, result.output
    ablation = load_ablation(CONFIG, quick=True, out=tmp_path / "abl")
    data = json.loads((ablation.out / "ablation.json").read_text())
    assert "| asymmetric (default) |" in result.output  # the table is printed
    lines: list[str] = []

    # Seven checkpoints, each with the architecture its variant asks for.
    models = {v.name: json.loads((ablation.checkpoint_dir(v) / "config.json").read_text()) for v in ablation.variants}
    assert {m["model"]["mask"] for m in models.values()} == {"asymmetric", "joint", "isolated"}
    assert models["action expert x0.5"]["model"]["action_dim"] == 64
    assert models["action expert x2"]["model"]["action_ffn"] == 1024
    assert models["input 128 px"]["model"]["image_height"] == 128
    assert models["no video co-training"]["model"]["video_loss_weight"] == 0.0
    assert all(m["training"]["options"]["steps"] == 2 for m in models.values())

    # Every entry in both modes; the default paired with itself is exactly zero, others carry an interval.
    cells = _cells(data)
    names = [v.name for v in ablation.variants] + ["asymmetric (default), 2 steps"]
    assert set(cells) == {(n, m) for n in names for m in ("pseudo", "closed-loop")}
    assert all(c["summary"]["num_scenes"] == 2 for c in cells.values())
    for row in data["differences"]:
        low, high = row["ci95"]
        assert low <= row["difference"] <= high and row["num_scenes"] == 2
        if row["entry"] == ablation.default.name:
            assert row["difference"] == 0.0 and row["ci95"] == [0.0, 0.0]
    table = (ablation.out / "ablation.md").read_text()
    assert table.count("\n| ") == len(names) + 1 and "(reference)" in table and "87.4 vs 88.8" in table
    assert (ablation.out / "scores" / "leaderboard.md").is_file()

    # Stopped after the default's first saved step (its state is kept, its checkpoint not yet
    # written), then run again: only the default trains, from step 1, to the same weights; nothing
    # else is retrained or rescored, and the same table comes out.
    default = ablation.checkpoint_dir(ablation.default)
    weights = (default / "model.safetensors").read_bytes()
    stamps = {v.name: os.stat(ablation.checkpoint_dir(v) / "model.safetensors").st_mtime_ns for v in ablation.variants}
    assert json.loads((default / "train_state" / "progress.json").read_text())["step"] == 1
    for name in ("config.json", "model.safetensors"):
        (default / name).unlink()
    lines.clear()
    again = run_ablation(ablation, echo=lines.append)
    trained = [line for line in lines if line.startswith("trained: ")]
    assert len(trained) == 6 and any(line.startswith(f"training {ablation.default.name}: ") for line in lines)
    assert json.loads((default / "config.json").read_text())["training"]["resumed_from_step"] == 1
    assert (default / "model.safetensors").read_bytes() == weights  # resume is bit-exact on a CPU
    for v in ablation.variants[1:]:
        assert os.stat(ablation.checkpoint_dir(v) / "model.safetensors").st_mtime_ns == stamps[v.name]
    assert again["differences"] == data["differences"]
    # The same table, but for the default's training minutes (its resumed run took its own time).
    assert _without(table, "train min") == _without((ablation.out / "ablation.md").read_text(), "train min")


def test_a_checkpoint_trained_otherwise_is_refused_not_overwritten(tmp_path):
    quick = load_ablation(CONFIG, quick=True, out=tmp_path / "abl")
    variant = quick.variants[1]  # joint
    directory = quick.checkpoint_dir(variant)
    directory.mkdir(parents=True)
    shipped = Path(__file__).resolve().parents[2] / "agents" / "metis" / "default"
    for name in ("config.json", "model.safetensors"):
        (directory / name).write_bytes((shipped / name).read_bytes())  # asymmetric, 5000 steps: not this variant
    before = (directory / "config.json").read_bytes()
    with pytest.raises(AblationError, match=r"trained otherwise.*joint mask.*model\.mask.*options\.steps"):
        finished(quick, variant)
    assert (directory / "config.json").read_bytes() == before
    assert not finished(quick, quick.variants[2])  # no checkpoint yet: to be trained


def test_the_paired_interval_agrees_with_scipys_bootstrap():
    from scipy import stats

    from metis_eval.runs.summary import paired_difference

    rng = np.random.default_rng(3)
    base = rng.uniform(0, 1, 200)
    better = np.clip(base + rng.normal(0.05, 0.1, 200), 0, 1)
    a = {f"s{i}": float(v) for i, v in enumerate(better)}
    b = {f"s{i}": float(v) for i, v in enumerate(base)}
    result = paired_difference(a, b)
    diff = better - base
    ref = stats.bootstrap((diff,), np.mean, n_resamples=4000, method="percentile", random_state=0)
    assert result["difference"] == pytest.approx(diff.mean(), abs=1e-12)
    # Monte Carlo: 1000 vs 4000 resamples agree to a fraction of the interval's width.
    width = ref.confidence_interval.high - ref.confidence_interval.low
    assert abs(result["ci95"][0] - ref.confidence_interval.low) < 0.1 * width
    assert abs(result["ci95"][1] - ref.confidence_interval.high) < 0.1 * width
    # Pairing: far narrower than the difference of the two unpaired means' own spread.
    assert result["ci95"][1] - result["ci95"][0] < 0.5 * (2 * 1.96 * base.std() / np.sqrt(200))


def test_paired_scenes_missing_from_one_run_count_zero_there():
    from metis_eval.runs.summary import paired_difference

    result = paired_difference({"a": 0.8, "b": 0.6}, {"a": 0.5}, expected=4)
    assert result["num_scenes"] == 4
    assert result["difference"] == pytest.approx((0.3 + 0.6 + 0 + 0) / 4)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--image-size", "100"], "--image-size: MetisConfig.image_height: expected a multiple of"),
        (["--action-dim", "4"], "Invalid value for '--action-dim'"),
    ],
)
def test_the_train_flags_of_the_ablation_refuse_bad_values_naming_the_flag(tmp_path, args, message):
    from typer.testing import CliRunner

    from metis_eval.cli.main import app

    result = CliRunner().invoke(app, ["train", "--suite", "mini", "--out", str(tmp_path / "c"), *args])
    assert result.exit_code == 2 and message in result.output
    assert not (tmp_path / "c").exists()  # refused before any data was built


def test_ablation_cli_refuses_a_bad_config_in_one_line(tmp_path):
    from typer.testing import CliRunner

    from metis_eval.cli.main import app

    path = _write(tmp_path, '[[variants]]\nname = "a"\nmask = "jiont"\n')
    result = CliRunner().invoke(app, ["ablation", str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "variants[0].mask: expected one of" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "o").exists()


def test_a_training_run_in_process_fails_as_its_process_would(tmp_path):
    from metis_eval.ablation.run import _call, _cli

    command = _cli("train", "--suite", "mini", "--image-size", "100", "--out", str(tmp_path / "c"))
    with pytest.raises(AblationError, match=r"training 'x' failed \(exit 2\)"):
        _call(command, "training 'x'", isolate=False)
    assert not (tmp_path / "c").exists()  # refused before any data was built, as in its own process
