"""A checkpoint whose ``config.json`` describes a far larger model than its weights (issue 14, item 8).

The paper preset's ``config.json`` next to the tiny shipped weights used to build the whole 6B
model (24 GB of float32, randomly initialised) before comparing a single shape: 102 s and then an
allocator error that named no file. Loading now builds the model on the meta device and compares
it with the safetensors header first. Each load runs under a capped address space, so that a
regression fails these tests with an allocator error instead of exhausting the machine's memory.
"""

from __future__ import annotations

import contextlib
import json
import resource
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agents.metis.checkpoint import CONFIG, DEFAULT_CHECKPOINT, WEIGHTS, CheckpointError, load_checkpoint
from agents.metis.config import preset
from metis_eval.cli.main import app

HEADROOM = 4 * 2**30
"""Address space a load may add: far above what the tiny weights need, far below the paper's 24 GB."""
MAX_LOAD_S = 3.0
"""Generous for a header check (about 0.15 s warm, 1 s in a fresh process); the old load took 102 s."""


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
