"""Hostile checkpoints: a ``config.json`` that does not fit its weights, bad config values, bad weights.

The paper preset's ``config.json`` next to the tiny shipped weights used to build the whole 6B
model (24 GB of float32, randomly initialised) before comparing a single shape: 102 s and then an
allocator error that named no file (issue 14, item 8). Loading now builds the model on the meta
device and compares it with the safetensors header first. Each load runs under a capped address
space, so that a regression fails these tests with an allocator error instead of exhausting the
machine's memory.

A hostile test then found that ``"depth": 1000000000`` still hung the loader (the meta build
alone, still running at 120 s with memory growing), that a value of the wrong type or sign gave
one line that named neither the file nor the field, and that NaN weights loaded (every scene then
failed as ``agent_error``). Every model value is now checked against its declared type and range
(``agents.metis.config.LIMITS``) before anything is built, and every weight is checked finite.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import resource
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import safetensors.torch
import torch
from typer.testing import CliRunner

from agents.metis.checkpoint import (
    CONFIG,
    DEFAULT_CHECKPOINT,
    WEIGHTS,
    CheckpointError,
    load_checkpoint,
    read_config,
    sha256_file,
)
from agents.metis.config import LIMITS, MetisConfig, check_values, preset
from metis_eval.cli.main import app

HEADROOM = 4 * 2**30
"""Address space a load may add: far above what the tiny weights need, far below the paper's 24 GB."""
MAX_LOAD_S = 3.0
"""Generous for a header check (about 0.15 s warm, 1 s in a fresh process); the old load took 102 s."""
MAX_REFUSAL_S = 1.0
"""A refused config value: checked before anything is built (well under 10 ms); depth 1e9 used to hang."""
SHIPPED = sorted(path.parent for path in DEFAULT_CHECKPOINT.parent.glob(f"*/{CONFIG}"))
"""Every checkpoint shipped in the repository (default, v1, walk)."""


@contextlib.contextmanager
def capped_address_space(headroom: int = HEADROOM) -> Iterator[None]:
    """Lower the soft address-space limit to the current size plus ``headroom``, then restore it.

    Only the soft limit changes (the hard one stays), so the old limit can always be put back.
    """
    status = Path("/proc/self/status")
    if not status.is_file():  # not Linux: run uncapped
        yield
        return
    (vm_kb,) = [int(line.split()[1]) for line in status.read_text().splitlines() if line.startswith("VmSize:")]
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = vm_kb * 1024 + headroom
    resource.setrlimit(resource.RLIMIT_AS, (cap if hard == resource.RLIM_INFINITY else min(cap, hard), hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@pytest.fixture
def paper_config_tiny_weights(tmp_path: Path) -> Path:
    """The shipped checkpoint with its ``config.json`` model replaced by the paper preset.

    The normalisation statistics are widened to the paper's 48 latent channels, so that the
    config is valid on its own and only the weights disagree with it.
    """
    target = tmp_path / "paper-ckpt"
    shutil.copytree(DEFAULT_CHECKPOINT, target, ignore=shutil.ignore_patterns("train_state"))
    document = json.loads((target / CONFIG).read_text())
    paper = preset("paper")
    document["model"] = paper.to_dict()
    document["normalization"]["latent_mean"] = [0.0] * paper.latent_channels
    document["normalization"]["latent_std"] = [1.0] * paper.latent_channels
    (target / CONFIG).write_text(json.dumps(document))
    return target


def test_paper_config_with_tiny_weights_fails_fast_naming_file_and_tensor(paper_config_tiny_weights):
    start = time.perf_counter()
    with capped_address_space(), pytest.raises(CheckpointError) as err:
        load_checkpoint(paper_config_tiny_weights)
    assert time.perf_counter() - start < MAX_LOAD_S
    message = str(err.value)
    assert message.startswith(f"{paper_config_tiny_weights / WEIGHTS}: ") and "\n" not in message
    # the MoT's first tensor, with the paper's shape and the file's
    assert "mot.video.text_embedding.0.weight: expected shape (3072, 4096), found (192, 64)" in message
    assert "missing tensors ['mot.video.blocks.4." in message  # depth 30 against the file's 4
    assert "unexpected tensors ['text.table']" in message  # the paper preset's T5 has no tensors here


def test_score_cli_prints_one_error_line_for_it(paper_config_tiny_weights, tmp_path):
    out = tmp_path / "run"
    args = ["score", "--agent", "metis", "--checkpoint", str(paper_config_tiny_weights), "--num-scenes", "1"]
    with capped_address_space():
        result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert type(result.exception) is SystemExit and "Traceback" not in result.output  # handled, not raised
    (line,) = [line for line in result.output.splitlines() if "error:" in line]
    assert str(paper_config_tiny_weights / WEIGHTS) in line and "mot.video.text_embedding.0.weight" in line
    assert not (out / "results.sqlite").exists()  # nothing ran, nothing was written


@pytest.fixture
def shipped_copy(tmp_path: Path) -> Path:
    """A copy of the shipped checkpoint, to damage."""
    target = tmp_path / "ckpt"
    shutil.copytree(DEFAULT_CHECKPOINT, target, ignore=shutil.ignore_patterns("train_state"))
    return target


def _edit_model(directory: Path, **fields) -> Path:
    """Replace fields of the checkpoint's model config; returns its ``config.json``."""
    config = directory / CONFIG
    document = json.loads(config.read_text())
    document["model"].update(fields)
    config.write_text(json.dumps(document))
    return config


@pytest.mark.timeout(30)  # the unchecked depth hung far longer: fail the regression here, not at 15 minutes
def test_a_depth_of_a_billion_is_refused_in_well_under_a_second_naming_file_and_field(shipped_copy):
    config = _edit_model(shipped_copy, depth=1_000_000_000)
    start = time.perf_counter()
    with capped_address_space(), pytest.raises(CheckpointError) as err:
        load_checkpoint(shipped_copy)
    assert time.perf_counter() - start < MAX_REFUSAL_S
    assert str(err.value) == f"{config}: model.depth: expected an integer in [1, 128], found 1000000000 (int)"


@pytest.mark.parametrize(
    ("field", "value", "found"),
    [
        ("depth", -1, "-1 (int)"),
        ("depth", True, "True (bool)"),  # a bool is an int to Python, never to a config
        ("depth", 4.0, "4.0 (float)"),
        ("depth", "4", "'4' (str)"),
        ("video_dim", 10**7, "10000000 (int)"),
        ("num_heads", 0, "0 (int)"),
        ("head_dim", None, "None (NoneType)"),
        ("image_height", -64, "-64 (int)"),
        ("text_len", 10**9, "1000000000 (int)"),
        ("text_vocab", 1, "1 (int)"),  # the hashed tokenizer takes ids modulo vocab - 1
        ("eps", "1e-6", "'1e-6' (str)"),
        ("eps", float("nan"), "nan (float)"),  # Python's json writes and reads NaN
        ("train_shift", -5.0, "-5.0 (float)"),
        ("rope_theta", float("inf"), "inf (float)"),
        ("codec_channels", 64, "64 (int)"),
        ("codec_channels[1]", [16, -32, 64], "-32 (int)"),
        ("patch[1]", [1, 2.0, 2], "2.0 (float)"),
        ("wan_sign", 1, "1 (int)"),
        ("mask", 3, "3 (int)"),
        ("task", ["drive"], "['drive'] (list)"),
    ],
)
def test_a_config_value_of_the_wrong_type_or_range_names_the_file_and_the_field(shipped_copy, field, value, found):
    config = _edit_model(shipped_copy, **{field.split("[")[0]: value})
    start = time.perf_counter()
    with capped_address_space(), pytest.raises(CheckpointError) as err:
        load_checkpoint(shipped_copy)
    assert time.perf_counter() - start < MAX_REFUSAL_S
    message = str(err.value)
    assert message.startswith(f"{config}: model.{field}: expected ") and "\n" not in message
    assert message.endswith(f"found {found}")


@pytest.mark.parametrize(
    ("fields", "named", "expected"),
    [
        ({"freq_dim": 63}, "model.freq_dim", "expected an even size"),  # cos and sin halves: 62 != 63 at inference
        ({"spatial_stride": 12}, "model.spatial_stride", "expected a power of 2"),
        ({"patch": [1, 2, 3]}, "model.image_width", "a multiple of spatial_stride * patch[2] = 24, found 64"),
        # the patch embedding does not depend on the image size: the tiny weights loaded, then every
        # plan would have attended 3 * 65536 tokens
        ({"image_height": 4096, "image_width": 4096}, "model.image_height", "at most 16384 video tokens"),
        ({"num_heads": 256, "head_dim": 512}, "model.num_heads", "num_heads * head_dim <= 16384"),
    ],
)
def test_config_values_that_do_not_fit_together_name_the_file_and_the_field(shipped_copy, fields, named, expected):
    config = _edit_model(shipped_copy, **fields)
    with capped_address_space(), pytest.raises(CheckpointError) as err:
        load_checkpoint(shipped_copy)
    assert str(err.value).startswith(f"{config}: {named}") and expected in str(err.value)


@pytest.mark.parametrize(
    ("section", "value", "named"),
    [
        ("training", ["not", "an", "object"], "training: expected an object, found list"),
        ("weights", {"sha256": 12}, "weights.sha256: expected 64 lowercase hex digits, found 12"),
        ("weights", {"file": WEIGHTS}, "weights.sha256: expected 64 lowercase hex digits, found None"),
    ],
)
def test_the_other_sections_the_loader_reads_are_checked(shipped_copy, section, value, named):
    config = shipped_copy / CONFIG
    config.write_text(json.dumps(json.loads(config.read_text()) | {section: value}))
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(shipped_copy)
    assert str(err.value) == f"{config}: {named}"


@pytest.mark.parametrize(
    ("text", "found"),
    [
        ("[" * 100_000 + "]" * 100_000, "found RecursionError: maximum recursion depth exceeded"),
        ('{"depth": ' + "9" * 5000 + "}", "found ValueError: Exceeds the limit (4300 digits)"),
        (" " * (16 * 2**20 + 1), f"expected a config of at most {16 * 2**20} bytes, found {16 * 2**20 + 1}"),
    ],
    ids=["deeply-nested", "5000-digit-int", "over-16-MiB"],
)
def test_json_that_python_cannot_parse_names_the_file(shipped_copy, text, found):
    config = shipped_copy / CONFIG
    config.write_text(text)
    with capped_address_space(), pytest.raises(CheckpointError) as err:
        load_checkpoint(shipped_copy)
    assert str(err.value).startswith(f"{config}: ") and found in str(err.value)


def test_normalization_values_of_the_wrong_type_name_the_field(shipped_copy):
    config = shipped_copy / CONFIG
    document = json.loads(config.read_text())
    document["normalization"]["ego_std"] = ["1", "1", "1", "1"]  # numpy would have read the strings
    config.write_text(json.dumps(document))
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(shipped_copy)
    assert str(err.value).startswith(f"{config}: normalization.ego_std: expected finite values of shape (4,)")


def _poison(directory: Path, name: str, value: float, dtype: torch.dtype = torch.float32) -> Path:
    """Set one element of tensor ``name`` to ``value`` (the file in ``dtype``); the digest is updated."""
    weights = directory / WEIGHTS
    tensors = {k: v.to(dtype) for k, v in safetensors.torch.load_file(str(weights)).items()}
    tensors[name].view(-1)[-1] = value
    safetensors.torch.save_file(tensors, str(weights))
    config = directory / CONFIG
    document = json.loads(config.read_text())
    document["weights"]["sha256"] = sha256_file(weights)
    config.write_text(json.dumps(document))
    return weights


@pytest.mark.parametrize(
    ("name", "value", "counts"),
    [
        ("mot.video.blocks.2.ffn.0.weight", float("nan"), "1 NaN and 0 inf of 147456"),
        ("codec.to_rgb.bias", float("inf"), "0 NaN and 1 inf of 3"),
        ("text.table", float("-inf"), "0 NaN and 1 inf of 65536"),
    ],
)
def test_nan_and_inf_weights_are_refused_naming_the_tensor(shipped_copy, name, value, counts):
    weights = _poison(shipped_copy, name, value)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(shipped_copy)
    assert str(err.value) == f"{weights}: expected finite weights, found NaN or inf values in {name} ({counts})"


def test_a_float64_weight_too_large_for_float32_is_refused_as_inf(shipped_copy):
    weights = _poison(shipped_copy, "mot.action.head.bias", 1e300, torch.float64)
    with pytest.raises(CheckpointError, match=r"mot\.action\.head\.bias \(0 NaN and 1 inf of 3\)") as err:
        load_checkpoint(shipped_copy)
    assert str(err.value).startswith(f"{weights}: ")


@pytest.mark.parametrize("directory", SHIPPED, ids=[path.name for path in SHIPPED])
def test_the_shipped_checkpoints_validate_and_load(directory):
    model = read_config(directory)["model"]
    check_values({f.name: f.default for f in dataclasses.fields(MetisConfig)} | model, f"{directory}: model")
    policy = load_checkpoint(directory)
    assert policy.config == MetisConfig.from_dict(model) and policy.config.to_dict() == model


@pytest.mark.parametrize("name", ["tiny", "paper"])
def test_both_presets_validate_with_room_to_spare(name):
    config = preset(name)
    assert MetisConfig.from_dict(config.to_dict()) == config
    # every numeric field has a declared range, at least 4x the paper's value where the code leaves it free
    numeric = {f.name for f in dataclasses.fields(MetisConfig) if f.type not in ("str", "bool")}
    assert set(LIMITS) == numeric
    fixed = {"num_waypoints", "action_channels", "ego_dim", "codec_channels"}  # fixed by the task or the stride
    for field in sorted(set(LIMITS) - fixed):
        values = getattr(config, field)
        assert all(4 * v <= LIMITS[field].high for v in (values if isinstance(values, tuple) else (values,))), field


@pytest.mark.timeout(60)  # the unchecked depth hung the driver
def test_score_cli_prints_one_error_line_naming_the_config_field(shipped_copy, tmp_path):
    config = _edit_model(shipped_copy, depth=1_000_000_000)
    out = tmp_path / "run"
    args = ["score", "--agent", "metis", "--checkpoint", str(shipped_copy), "--suite", "mini", "--num-scenes", "1"]
    with capped_address_space():
        result = CliRunner().invoke(app, [*args, "--mode", "pseudo", "--no-record", "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert type(result.exception) is SystemExit and "Traceback" not in result.output  # handled, not raised
    (line,) = [line for line in result.output.splitlines() if "error:" in line]
    assert f"{config}: model.depth: expected an integer in [1, 128], found 1000000000" in line
    assert not (out / "results.sqlite").exists()  # nothing ran, nothing was written
