"""Checkpoints: exact round trip, pickles refused, damage reported with the file and field."""

import json

import numpy as np
import pytest
import safetensors.torch
import torch

from agents.metis.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from agents.metis.config import preset
from agents.metis.normalization import NormStats
from agents.metis.policy import MetisPolicy


def _policy(mask="asymmetric") -> MetisPolicy:
    stats = NormStats(
        np.array([10.0, 0.1, 0.2, 0.05]),
        np.array([4.0, 0.3, 0.9, 0.4]),
        np.linspace(0, 1, 24).reshape(8, 3),
        np.linspace(1, 2, 24).reshape(8, 3),
        np.linspace(-1, 1, 16),
        np.linspace(0.5, 1.5, 16),
    )
    policy = MetisPolicy.create(preset("tiny", mask=mask), stats, seed=3)
    with torch.no_grad():
        for p in policy.model.parameters():
            p.normal_(0, 0.05)  # non-zero heads, so plans depend on every weight
    return policy.eval()


def test_round_trip_is_bit_exact(tmp_path):
    policy = _policy()
    save_checkpoint(policy, tmp_path / "ckpt", metadata={"suite": "unit"})
    loaded = load_checkpoint(tmp_path / "ckpt")
    for original, restored in ((policy.model, loaded.model), (policy.codec, loaded.codec), (policy.text, loaded.text)):
        a, b = original.state_dict(), restored.state_dict()
        assert a.keys() == b.keys()
        assert all(torch.equal(a[k], b[k]) for k in a)
    assert loaded.config == policy.config
    for field in ("ego_mean", "action_std", "latent_mean"):
        assert np.array_equal(getattr(loaded.stats, field), getattr(policy.stats, field))
    assert loaded.metadata == {"suite": "unit"}
    images = np.random.default_rng(0).integers(0, 256, (2, 128, 128, 3), dtype=np.uint8)
    noise = torch.randn(2, 1, 8, 3, generator=torch.Generator().manual_seed(0))

    def plan(p):
        current = p.encode_current(images)
        ctx = p.context(np.ones((2, 2)), np.zeros((2, 2)), np.array([1, 2]), ["Go straight.", "Turn right."])
        return p.plan(current, ctx, noise, 2).poses

    assert np.array_equal(plan(policy), plan(loaded))
    # saving the loaded policy again gives the same bytes
    save_checkpoint(loaded, tmp_path / "again", metadata={"suite": "unit"})
    assert (tmp_path / "again/model.safetensors").read_bytes() == (tmp_path / "ckpt/model.safetensors").read_bytes()


@pytest.mark.parametrize("name", ["model.pt", "weights.pth", "last.ckpt", "x.pkl", "pytorch_model.bin"])
def test_pickle_formats_are_refused(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(b"\x80\x04not really a pickle")
    with pytest.raises(CheckpointError, match="refusing a pickle-based checkpoint"):
        load_checkpoint(path)


def test_missing_and_damaged_files_are_named(tmp_path):
    with pytest.raises(CheckpointError, match="found nothing"):
        load_checkpoint(tmp_path / "nope")
    directory = save_checkpoint(_policy(), tmp_path / "ckpt")
    config = directory / "config.json"
    document = json.loads(config.read_text())

    weights = directory / "model.safetensors"
    good = weights.read_bytes()
    weights.write_bytes(good[:-10] + b"0123456789")
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(directory)
    weights.write_bytes(good)

    config.write_text("{not json")
    with pytest.raises(CheckpointError, match="expected JSON"):
        load_checkpoint(directory)
    config.write_text(json.dumps({**document, "format": "something-else"}))
    with pytest.raises(CheckpointError, match="format"):
        load_checkpoint(directory)
    config.write_text(json.dumps({**document, "model": {**document["model"], "depht": 3}}))
    with pytest.raises(CheckpointError, match=r"unknown MetisConfig fields \['depht'\]"):
        load_checkpoint(directory)
    bad_stats = {**document["normalization"], "action_std": [[1.0, 1.0]]}
    config.write_text(json.dumps({**document, "normalization": bad_stats}))
    with pytest.raises(CheckpointError, match=r"normalization.action_std: expected finite values of shape \(8, 3\)"):
        load_checkpoint(directory)
    (directory / "config.json").unlink()
    with pytest.raises(CheckpointError, match=r"config\.json"):
        load_checkpoint(directory)


def test_tensor_shape_mismatch_names_the_tensor(tmp_path):
    directory = save_checkpoint(_policy(), tmp_path / "ckpt")
    tensors = safetensors.torch.load_file(str(directory / "model.safetensors"))
    tensors["mot.action.head.weight"] = torch.zeros(3, 7)
    safetensors.torch.save_file(tensors, str(directory / "model.safetensors"))
    document = json.loads((directory / "config.json").read_text())
    from agents.metis.checkpoint import sha256_file

    document["weights"]["sha256"] = sha256_file(directory / "model.safetensors")
    (directory / "config.json").write_text(json.dumps(document))
    with pytest.raises(CheckpointError, match=r"mot.action.head.weight: expected shape \(3, 128\), found \(3, 7\)"):
        load_checkpoint(directory)
