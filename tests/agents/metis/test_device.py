"""Device and precision options of Metis (issue 16, items 1 and 4), tested on the CPU.

- ``device=cpu, dtype=float32`` plans of the shipped checkpoint equal the golden plans written
  before the options existed (``tests/fixtures/golden/metis_plans_cpu.json``): bit for bit on
  the machine that wrote them, and within 0.1 mm asserted, because another CPU's float32 kernels
  (AVX-512 or not) may round differently while any change to the model moves plans by far more;
- a model of the ``paper`` preset's width (2 layers, the smallest frames the preset allows) runs
  its forward pass, and action-only inference from the cached current frame equals the uncached
  computation;
- an unavailable or unknown device is one clear ``ValueError`` when the agent is built (and one
  ``error:`` line from the CLI); bfloat16 and float16 autocast on the CPU give finite plans;
- ``compile=True`` is wired to ``torch.compile`` of the model's inference entry points.

The CUDA tests at the end run only where a GPU is visible.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from agents import make_agent
from agents.metis.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
from agents.metis.config import preset
from agents.metis.device import autocast, resolve_device, resolve_dtype
from agents.metis.model import MetisModel, count_parameters
from agents.metis.sampling import sample_actions
from tests import golden_metis
from tests.agents.metis.helpers import inputs

CUDA = torch.cuda.is_available()


@pytest.fixture(scope="module")
def golden() -> dict:
    return json.loads(golden_metis.GOLDEN.read_text())


PLAN_TOLERANCE_M = 1e-4  # another CPU's kernels may round differently; a model change moves plans far more


@pytest.fixture(scope="module")
def observations(golden):
    return golden_metis.observations()


def _why(golden, observations, plans, stored) -> str:
    """The failure message: how far off, and whether the cameras the model saw changed too."""
    cameras = [golden_metis.camera_sha256(o) for o in observations] == golden["camera_sha256"]
    hint = (
        ""
        if cameras
        else (
            "; the rendered cameras differ from the golden ones too (a renderer or scene change, not the model?"
            " if intended, rewrite them with `python -m tests.golden_metis`)"
        )
    )
    return f"max |difference| {np.abs(np.array(plans) - np.array(stored)).max():.3g} m{hint}"


# ---- (a) the CPU plans are today's plans (bit for bit where they were written) -------------


@pytest.mark.parametrize("variant", sorted(golden_metis.VARIANTS))
def test_cpu_float32_plans_equal_the_golden_plans(golden, observations, variant):
    stored = golden["plans"][variant]
    plans = golden_metis.plans(stored["options"], observations, device="cpu", dtype="float32")
    assert np.allclose(plans, stored["poses"], rtol=0, atol=PLAN_TOLERANCE_M), f"{variant}: " + _why(
        golden, observations, plans, stored["poses"]
    )


@pytest.mark.skipif(CUDA, reason="auto picks the GPU here")
def test_the_defaults_are_the_cpu_in_float32(golden, observations):
    agent = make_agent("metis", steps=2)
    assert agent.device == torch.device("cpu") and agent.dtype == torch.float32
    assert agent.policy.device == torch.device("cpu") and agent.policy.compute_dtype == torch.float32
    plans = golden_metis.plans(golden["plans"]["steps2"]["options"], observations)  # device and dtype left out
    explicit = golden_metis.plans(golden["plans"]["steps2"]["options"], observations, device="cpu", dtype="float32")
    assert np.array_equal(np.array(plans), np.array(explicit))  # the same computation, so exactly
    assert np.allclose(plans, golden["plans"]["steps2"]["poses"], rtol=0, atol=PLAN_TOLERANCE_M)


# ---- (b) paper width: a forward pass, and cached == uncached --------------------------------


def paper_width_config():
    """The ``paper`` preset's widths and heads with 2 layers and the smallest frames it allows.

    Frames must be a multiple of spatial_stride * patch = 32 px, so 32 x 32 px: a 2 x 2 latent,
    one token per latent frame (C 1, F 2, A 8 tokens). The built-in text table stands in for T5,
    which the model itself never sees (it takes the context tokens, 4096 wide as in the paper).
    """
    return dataclasses.replace(preset("paper"), depth=2, image_height=32, image_width=32, text_encoder="builtin")


@pytest.fixture(scope="module")
def paper_width_model():
    torch.manual_seed(0)
    model = MetisModel(paper_width_config()).eval()  # float32: 1.6 GB
    with torch.no_grad():  # Wan zero-initialises the heads, which would make every output zero
        for head in (model.action.head, model.video.head.head):
            head.weight.normal_(0.0, 0.02)
            head.bias.normal_(0.0, 0.02)
    yield model
    del model


def test_paper_width_model_runs_a_forward_pass(paper_width_model):
    model, cfg = paper_width_model, paper_width_model.config
    assert (cfg.video_dim, cfg.action_dim, cfg.num_heads, cfg.head_dim, cfg.depth) == (3072, 1024, 24, 128, 2)
    assert count_parameters(model) > 400e6
    x = _float(inputs(model, batch=2))
    with torch.no_grad():
        video, actions = model(x.latents, x.s_v, x.actions, x.s_a, x.ctx)
    h, w = cfg.latent_size
    assert video.shape == (2, 48, cfg.latent_frames, h, w) and actions.shape == (2, 8, 3)
    assert torch.isfinite(video).all() and torch.isfinite(actions).all() and actions.abs().max() > 0


def test_paper_width_cached_action_only_inference_equals_the_uncached_computation(paper_width_model):
    model = paper_width_model
    # One observation, two samples: the batch-by-sample layout is the tiny model's check
    # (test_flow_and_sampling.py, batch 2 x 3 samples); this one is about the paper's widths.
    x = _float(inputs(model, batch=1))
    noise = torch.randn(1 * 2, 8, 3, generator=torch.Generator().manual_seed(5))
    with torch.no_grad():
        full = model(x.latents, x.s_v, x.actions, x.s_a, x.ctx)[1]  # [C | F | A], nothing cached
        cached = model.action_output(model.prefill(x.latents[:, :, :1], x.ctx), x.actions, x.s_a)
        sampled_cached = sample_actions(model, x.latents[:, :, :1], x.ctx, noise, 2, cache=True)
        sampled_fresh = sample_actions(model, x.latents[:, :, :1], x.ctx, noise, 2, cache=False)
    # the blockwise attention runs the same arithmetic for the action rows in all of them
    assert torch.equal(full, cached)
    assert torch.equal(sampled_cached, sampled_fresh)
    assert (sampled_cached - noise).abs().max() > 1e-6


def _float(x):
    return dataclasses.replace(x, **{f.name: getattr(x, f.name).float() for f in dataclasses.fields(x)})


# ---- (c) devices that are not there, and autocast on the CPU ------------------------------


@pytest.mark.skipif(CUDA, reason="this machine has a GPU")
@pytest.mark.parametrize(
    ("device", "says"),
    [
        ("cuda", r"metis: device: cannot use 'cuda': .*(no CUDA support|sees no GPU).*; available here: cpu"),
        ("cuda:7", r"metis: device: cannot use 'cuda:7': .*(no CUDA support|sees no GPU|has \d GPU)"),
        ("nonsense", r"metis: device: expected auto, cpu, cuda or cuda:N, found 'nonsense'"),
        ("meta", r"metis: device: expected auto, cpu, cuda or cuda:N, found 'meta'"),
    ],
)
def test_an_unavailable_device_is_refused_when_the_agent_is_built(device, says, tmp_path):
    with pytest.raises(ValueError, match=says) as caught:
        make_agent("metis", device=device)
    assert "\n" not in str(caught.value)
    with pytest.raises(ValueError, match=says):  # before the checkpoint is even looked at
        make_agent("metis", device=device, checkpoint=str(tmp_path / "missing"))


def test_mps_is_refused_with_the_reason():
    with pytest.raises(ValueError, match=r"metis: device: 'mps' is not supported yet: .*float64.*use device=cpu"):
        make_agent("metis", device="mps")


@pytest.mark.skipif(torch.backends.mps.is_available(), reason="this machine has MPS")
def test_mps_off_macos_is_refused_by_the_shared_resolver():
    with pytest.raises(ValueError, match=r"--device: cannot use 'mps': .*MPS.*; available here: cpu"):
        resolve_device("mps", option="--device")
    with pytest.raises(ValueError, match=r"--device: expected auto, cpu, cuda or cuda:N, found .mps."):
        resolve_device("mps", option="--device", kinds=("cpu", "cuda"))


def test_bad_dtypes_are_refused():
    with pytest.raises(ValueError, match=r"metis: dtype: expected auto, float32, bfloat16 or float16, found 'float64'"):
        make_agent("metis", dtype="float64")
    with pytest.raises(ValueError, match="dtype: expected"):
        resolve_dtype("int8", torch.device("cpu"))


@pytest.mark.skipif(CUDA, reason="this machine has a GPU")
def test_the_cli_prints_one_error_line_for_an_unavailable_device(tmp_path):
    from metis_eval.cli.main import app

    args = ["score", "--agent", "metis", "-o", "device=cuda", "--num-scenes", "1", "--mode", "pseudo"]
    result = CliRunner().invoke(app, [*args, "--no-record", "--out", str(tmp_path / "run")])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: metis: device: cannot use 'cuda'"), result.stderr
    assert not (tmp_path / "run" / "scenes").exists()


def test_resolution_rules_on_this_machine():
    cpu = torch.device("cpu")
    assert resolve_device(" CPU ") == cpu and resolve_device(cpu) == cpu
    expected = "cuda" if CUDA else ("mps" if torch.backends.mps.is_available() else "cpu")
    assert resolve_device("auto").type == expected
    assert resolve_dtype("auto", cpu) == torch.float32
    assert resolve_dtype("bf16", cpu) == torch.bfloat16 and resolve_dtype("FLOAT16", cpu) == torch.float16
    assert resolve_dtype(torch.bfloat16, cpu) == torch.bfloat16
    with autocast(cpu, torch.float32):
        assert not torch.is_autocast_enabled("cpu")
    with autocast(cpu, torch.bfloat16):
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16


@pytest.mark.parametrize("dtype", ["bfloat16", "float16"])
def test_low_precision_autocast_on_the_cpu_gives_finite_plans(golden, observations, dtype):
    reference = np.array(golden["plans"]["steps2"]["poses"])
    agent = make_agent("metis", **golden["plans"]["steps2"]["options"], device="cpu", dtype=dtype)
    assert agent.dtype == getattr(torch, dtype) and agent.policy.dtype == torch.float32  # weights stay float32
    plans = np.array([p.poses for p in agent.act_batch(observations)])
    assert np.isfinite(plans).all()
    # autocast rounds every matmul to 8 (bfloat16) or 11 (float16) significant bits: close, not equal
    assert 0 < np.abs(plans - reference).max() < 0.5


def test_with_video_and_future_frames_under_autocast(observations):
    agent = make_agent("metis", steps=2, device="cpu", dtype="bfloat16", with_video=True, show_future=True)
    plan = agent.act(observations[0])
    assert np.isfinite(plan.poses).all() and plan.info["predicted_frames"].shape[1:] == (64, 64, 3)


def test_load_checkpoint_places_the_model(tmp_path):
    policy = load_checkpoint(DEFAULT_CHECKPOINT, device="cpu")
    assert policy.device == torch.device("cpu") and policy.text.table.device == torch.device("cpu")
    with pytest.raises(ValueError, match="load_checkpoint: device: expected"):
        load_checkpoint(tmp_path / "missing", device="nonsense")


# ---- (d) compile ----------------------------------------------------------------------------


def test_compile_option_compiles_the_inference_entry_points(monkeypatch):
    compiled = []

    def fake_compile(fn, **options):
        compiled.append(fn.__name__)
        return fn

    monkeypatch.setattr(torch, "compile", fake_compile)
    agent = make_agent("metis", steps=2, compile=True)
    assert sorted(compiled) == ["action_output", "joint_output", "prefill"] and agent.policy.compiled
    assert not make_agent("metis", steps=2).policy.compiled


# ---- on a GPU only --------------------------------------------------------------------------


@pytest.mark.skipif(not CUDA, reason="needs a CUDA GPU")
@pytest.mark.parametrize(("dtype", "tolerance"), [("float32", 1e-3), ("bfloat16", 0.5)])
def test_cuda_plans_are_close_to_the_cpu_plans(golden, observations, dtype, tolerance):
    agent = make_agent("metis", **golden["plans"]["steps2"]["options"], device="cuda", dtype=dtype)
    plans = np.array([p.poses for p in agent.act_batch(observations)])
    assert np.abs(plans - np.array(golden["plans"]["steps2"]["poses"])).max() < tolerance
    again = np.array([p.poses for p in agent.act_batch(observations)])
    assert np.array_equal(plans, again)  # deterministic on one device and dtype
