"""Checkpoints: exact round trip, pickles refused, damage reported with the file and field."""

import dataclasses
import json

import numpy as np
import pytest
import safetensors.torch
import torch

from agents.metis.checkpoint import DEFAULT_CHECKPOINT, CheckpointError, load_checkpoint, save_checkpoint, sha256_file
from agents.metis.codec import CausalCodec
from agents.metis.config import MetisConfig, preset
from agents.metis.layers import Block
from agents.metis.model import MetisModel
from agents.metis.normalization import NormStats
from agents.metis.policy import MetisPolicy
from agents.metis.text import BuiltinTextEncoder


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


def _rewrite_weights(directory, tensors):
    """Replace the weights and update their digest, so that only the tensors themselves are wrong."""
    weights = directory / "model.safetensors"
    safetensors.torch.save_file(tensors, str(weights))
    document = json.loads((directory / "config.json").read_text())
    document["weights"]["sha256"] = sha256_file(weights)
    (directory / "config.json").write_text(json.dumps(document))
    return weights


def test_tensor_shape_mismatch_names_the_tensor(tmp_path):
    directory = save_checkpoint(_policy(), tmp_path / "ckpt")
    tensors = safetensors.torch.load_file(str(directory / "model.safetensors"))
    tensors["mot.action.head.weight"] = torch.zeros(3, 7)
    weights = _rewrite_weights(directory, tensors)
    with pytest.raises(
        CheckpointError, match=r"mot.action.head.weight: expected shape \(3, 128\), found \(3, 7\)"
    ) as err:
        load_checkpoint(directory)
    assert str(err.value).startswith(f"{weights}: ")


def test_missing_and_unexpected_tensors_are_named(tmp_path):
    directory = save_checkpoint(_policy(), tmp_path / "ckpt")
    tensors = safetensors.torch.load_file(str(directory / "model.safetensors"))
    del tensors["mot.action.head.bias"]
    tensors["mot.action.spare.weight"] = torch.zeros(2)
    tensors["vae.conv.weight"] = torch.zeros(2)
    weights = _rewrite_weights(directory, tensors)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(directory)
    message = str(err.value)
    assert message.startswith(f"{weights}: ") and "missing tensors ['mot.action.head.bias']" in message
    assert "unexpected tensors ['mot.action.spare.weight', 'vae.conv.weight'] (expected prefixes" in message


def test_an_integer_tensor_is_refused_and_a_float64_one_converted(tmp_path):
    policy = _policy()
    directory = save_checkpoint(policy, tmp_path / "ckpt")
    tensors = safetensors.torch.load_file(str(directory / "model.safetensors"))
    _rewrite_weights(directory, {**tensors, "mot.action.head.bias": torch.zeros(3, dtype=torch.int64)})
    with pytest.raises(CheckpointError, match=r"mot.action.head.bias: expected dtype torch.float32 .*found I64"):
        load_checkpoint(directory)
    # a float64 export loads into the float32 model converted exactly as Tensor.copy_ converts it
    _rewrite_weights(directory, {k: v.double() for k, v in tensors.items()})
    loaded = load_checkpoint(directory)
    assert loaded.dtype == torch.float32
    assert all(torch.equal(v, policy.model.state_dict()[k]) for k, v in loaded.model.state_dict().items())


def test_a_mismatching_config_is_refused_before_any_real_allocation(tmp_path, monkeypatch):
    directory = save_checkpoint(_policy(), tmp_path / "ckpt")
    document = json.loads((directory / "config.json").read_text())
    document["model"]["video_dim"] = 256  # small: before the fix this built the whole model
    (directory / "config.json").write_text(json.dumps(document))
    devices = []  # the default device each transformer block was built on: only meta has no storage
    build = Block.__init__
    monkeypatch.setattr(
        Block, "__init__", lambda self, *a: devices.append(torch.get_default_device().type) or build(self, *a)
    )
    with pytest.raises(
        CheckpointError, match=r"mot.video.text_embedding.0.weight: expected shape \(256, 64\), found \(192, 64\)"
    ):
        load_checkpoint(directory)
    assert devices and set(devices) == {"meta"}


def test_a_t5_checkpoint_still_asks_for_its_encoder_once_the_shapes_match(tmp_path):
    policy = _policy()
    policy.config, policy.text = dataclasses.replace(policy.config, text_encoder="t5"), None
    directory = save_checkpoint(policy, tmp_path / "ckpt")
    with pytest.raises(CheckpointError, match="pass t5_path"):
        load_checkpoint(directory)


def _load_as_before(directory) -> MetisPolicy:
    """What load_checkpoint did before meta-device checking: build on the CPU, then copy in."""
    document = json.loads((directory / "config.json").read_text())
    config = MetisConfig.from_dict(document["model"])
    stats = NormStats.from_dict(document["normalization"], "test", config.latent_channels)
    tensors = safetensors.torch.load_file(str(directory / "model.safetensors"))
    policy = MetisPolicy(config, MetisModel(config), CausalCodec(config), BuiltinTextEncoder(config), stats)
    for prefix, module in (("mot", policy.model), ("codec", policy.codec), ("text", policy.text)):
        module.load_state_dict({k[len(prefix) + 1 :]: v for k, v in tensors.items() if k.startswith(prefix + ".")})
    return policy.eval()


def test_the_shipped_checkpoint_loads_exactly_as_before():
    before, now = _load_as_before(DEFAULT_CHECKPOINT), load_checkpoint(DEFAULT_CHECKPOINT)
    for old, new in ((before.model, now.model), (before.codec, now.codec), (before.text, now.text)):
        a, b = (
            dict(old.named_parameters()) | dict(old.named_buffers()),
            dict(new.named_parameters()) | dict(new.named_buffers()),
        )
        assert a.keys() == b.keys()
        for name in a:
            assert torch.equal(a[name], b[name]) and a[name].stride() == b[name].stride(), name
            assert b[name].device.type == "cpu" and a[name].requires_grad == b[name].requires_grad, name
    images = np.random.default_rng(1).integers(0, 256, (2, 128, 128, 3), dtype=np.uint8)
    generator = torch.Generator().manual_seed(1)
    noise = torch.randn(2, 2, 8, 3, generator=generator)
    video = torch.randn(now.video_noise_shape(4), generator=generator)

    def outputs(p):
        current = p.encode_current(images)
        ctx = p.context(np.ones((2, 2)), np.zeros((2, 2)), np.array([0, 3]), ["Keep lane.", "Turn left."])
        plan = p.plan(current, ctx, noise, 2, with_video=True, video_noise=video)
        return plan.poses, plan.future.numpy(), p.decode(current.repeat_interleave(2, 0), plan.future)

    for old, new in zip(outputs(before), outputs(now), strict=True):
        assert np.array_equal(old, new)


def test_config_values_are_checked_before_any_conversion():
    # int() used to turn these into a valid-looking config: "16" -> 16, 16.5 -> 16, True -> 1
    for fields, named in (
        ({"codec_channels": ("16", "32", "64")}, r"MetisConfig\.codec_channels\[0\]: .*found '16' \(str\)"),
        ({"patch": (1, 2.5, 2)}, r"MetisConfig\.patch\[1\]: .*found 2\.5 \(float\)"),
        ({"patch": (True, 2, 2)}, r"MetisConfig\.patch\[0\]: .*found True \(bool\)"),
    ):
        with pytest.raises(ValueError, match=named):
            preset("tiny", **fields)
    with pytest.raises(ValueError, match=r"^ckpt/config\.json: model\.depth: expected an integer in \[1, 128\]"):
        MetisConfig.from_dict({"depth": 0}, source="ckpt/config.json")
    assert MetisConfig.from_dict({"train_shift": 5}).train_shift == 5  # an int is a valid float
