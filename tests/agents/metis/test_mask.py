"""METIS_MODEL.md section 7: the tests that prove the mask, on the tiny preset in float64."""

import dataclasses

import pytest
import torch

from agents.metis.model import attention_mask
from tests.agents.metis.helpers import inputs, randomised

MASKS = ("asymmetric", "joint", "isolated")


def test_mask_literal():
    # N_c = 2, N_f = 3, H = 2; rows are queries [C C F F F A A]
    base = [
        [1, 1, 0, 0, 0, 0, 0],
        [1, 1, 0, 0, 0, 0, 0],
        [1, 1, 1, 1, 1, "fa", "fa"],
        [1, 1, 1, 1, 1, "fa", "fa"],
        [1, 1, 1, 1, 1, "fa", "fa"],
        [1, 1, "af", "af", "af", 1, 1],
        [1, 1, "af", "af", "af", 1, 1],
    ]
    blocks = {"asymmetric": {"fa": 1, "af": 0}, "joint": {"fa": 1, "af": 1}, "isolated": {"fa": 0, "af": 0}}
    for mask, values in blocks.items():
        expected = torch.tensor([[values.get(v, v) for v in row] for row in base], dtype=torch.bool)
        assert torch.equal(attention_mask(2, 3, 2, mask), expected), mask


def _run(model, x, path="blockwise", keep_layers=False, drop_future=False):
    current, future = model.embed_clip(x.latents)
    tokens = {"c": current, "a": model.embed_actions(x.actions)}
    if not drop_future:
        tokens["f"] = future
    cond = model.conditioning(x.ctx, None if drop_future else x.s_v, x.s_a)
    return model.forward_tokens(dict(sorted(tokens.items())), cond, path=path, keep_layers=keep_layers)


def _changed_future(x, seed=7):
    g = torch.Generator().manual_seed(seed)
    latents = x.latents.clone()
    latents[:, :, 1:] = torch.randn(latents[:, :, 1:].shape, generator=g, dtype=torch.float64)
    return dataclasses.replace(x, latents=latents, s_v=torch.rand(x.s_v.shape, generator=g, dtype=torch.float64))


def _changed_actions(x, seed=8):
    g = torch.Generator().manual_seed(seed)
    return dataclasses.replace(
        x,
        actions=torch.randn(x.actions.shape, generator=g, dtype=torch.float64),
        s_a=torch.rand(x.s_a.shape, generator=g, dtype=torch.float64),
    )


@pytest.mark.parametrize("path", ["blockwise", "masked"])
@pytest.mark.parametrize("mask", ["asymmetric", "isolated"])
def test_actions_bit_identical_when_future_video_changes(mask, path):
    model = randomised(mask)
    x = inputs(model)
    with torch.no_grad():
        a1 = model(x.latents, x.s_v, x.actions, x.s_a, x.ctx, path=path)[1]
        x2 = _changed_future(x)
        a2 = model(x2.latents, x2.s_v, x2.actions, x2.s_a, x2.ctx, path=path)[1]
    assert torch.equal(a1, a2)


@pytest.mark.parametrize("mask", ["asymmetric", "isolated"])
def test_actions_identical_across_full_action_only_and_cached_paths(mask):
    model = randomised(mask)
    x = inputs(model)
    with torch.no_grad():
        full = model.action.head(_run(model, x).a)
        action_only = model.action.head(_run(model, x, drop_future=True).a)
        cache = model.prefill(x.latents[:, :, :1], x.ctx)
        cached = model.action_output(cache, x.actions, x.s_a)
        masked_full = model.action.head(_run(model, x, path="masked").a)
        masked_action_only = model.action.head(_run(model, x, path="masked", drop_future=True).a)
    # the blockwise path runs the same arithmetic in all three: bit for bit
    assert torch.equal(full, action_only)
    assert torch.equal(full, cached)
    # the masked path computes the same function with different kernels
    assert torch.allclose(masked_full, full, atol=1e-10, rtol=0)
    assert torch.allclose(masked_action_only, full, atol=1e-10, rtol=0)


def test_joint_actions_change_with_future_video():
    model = randomised("joint")
    x = inputs(model)
    with torch.no_grad():
        a1 = model(x.latents, x.s_v, x.actions, x.s_a, x.ctx)[1]
        x2 = _changed_future(x)
        a2 = model(x2.latents, x2.s_v, x2.actions, x2.s_a, x2.ctx)[1]
    assert (a1 - a2).abs().max() > 1e-6


@pytest.mark.parametrize("mask", MASKS)
def test_video_depends_on_actions_except_isolated(mask):
    model = randomised(mask)
    x = inputs(model)
    with torch.no_grad():
        h1, out1 = _run(model, x, keep_layers=True), model(x.latents, x.s_v, x.actions, x.s_a, x.ctx)[0]
        x2 = _changed_actions(x)
        h2, out2 = _run(model, x2, keep_layers=True), model(x2.latents, x2.s_v, x2.actions, x2.s_a, x2.ctx)[0]
    hidden_delta = (h1.f - h2.f).abs().max()
    future_delta = (out1[:, :, 1:] - out2[:, :, 1:]).abs().max()
    if mask == "isolated":
        assert hidden_delta == 0 and future_delta == 0
    else:
        assert hidden_delta > 1e-6 and future_delta > 1e-6


@pytest.mark.parametrize("mask", MASKS)
def test_current_frame_never_depends_on_future_or_actions(mask):
    model = randomised(mask)
    x = inputs(model)
    variants = [_changed_future(x), _changed_actions(x), _changed_actions(_changed_future(x, 3), 4)]
    with torch.no_grad():
        reference = _run(model, x, keep_layers=True)
        for other in variants:
            h = _run(model, other, keep_layers=True)
            for (c1, _, _), (c2, _, _) in zip(reference.layers, h.layers, strict=True):
                assert torch.equal(c1, c2)
        # and C's outputs equal a run on C alone (what the cache stores)
        out = model(x.latents, x.s_v, x.actions, x.s_a, x.ctx)[0][:, :, :1]
        alone = _run(model, dataclasses.replace(x, latents=x.latents), drop_future=True)
        assert torch.equal(reference.c, alone.c)
        assert torch.isfinite(out).all()


@pytest.mark.parametrize("mask", MASKS)
def test_jacobian_blocks(mask):
    model = randomised(mask)
    x = inputs(model, batch=1)
    current, future = (t.detach().clone().requires_grad_(True) for t in model.embed_clip(x.latents))
    tokens = {
        "c": current,
        "f": future,
        "a": model.embed_actions(x.actions).detach().clone().requires_grad_(True),
    }
    cond = model.conditioning(x.ctx, x.s_v, x.s_a)

    def grad(out_block: str, in_block: str) -> torch.Tensor:
        hidden = model.forward_tokens(tokens, cond)
        (g,) = torch.autograd.grad(getattr(hidden, out_block).sum(), tokens[in_block], allow_unused=True)
        return torch.zeros(1) if g is None else g

    assert grad("c", "f").abs().max() == 0
    assert grad("c", "a").abs().max() == 0
    assert grad("a", "c").abs().max() > 0
    assert grad("f", "c").abs().max() > 0
    a_from_f, f_from_a = grad("a", "f").abs().max(), grad("f", "a").abs().max()
    assert (a_from_f > 0) == (mask == "joint")
    assert (f_from_a > 0) == (mask != "isolated")


@pytest.mark.parametrize("mask", MASKS)
def test_masked_path_matches_blockwise_path(mask):
    model = randomised(mask)
    x = inputs(model)
    with torch.no_grad():
        v1, a1 = model(x.latents, x.s_v, x.actions, x.s_a, x.ctx, path="blockwise")
        v2, a2 = model(x.latents, x.s_v, x.actions, x.s_a, x.ctx, path="masked")
    assert torch.allclose(v1, v2, atol=1e-10, rtol=0)
    assert torch.allclose(a1, a2, atol=1e-10, rtol=0)


@pytest.mark.parametrize("mask", MASKS)
def test_batch_independence(mask):
    model = randomised(mask)
    x = inputs(model, batch=3)
    y = dataclasses.replace(x, latents=x.latents.clone(), actions=x.actions.clone(), ctx=x.ctx.clone())
    y.latents[1] += 1.0
    y.actions[1] -= 0.5
    y.ctx[1] *= 2.0
    y.s_v[1] = 0.9
    with torch.no_grad():
        v1, a1 = model(x.latents, x.s_v, x.actions, x.s_a, x.ctx)
        v2, a2 = model(y.latents, y.s_v, y.actions, y.s_a, y.ctx)
    for b in (0, 2):
        assert torch.allclose(v1[b], v2[b], atol=1e-12, rtol=0)
        assert torch.allclose(a1[b], a2[b], atol=1e-12, rtol=0)
    assert (a1[1] - a2[1]).abs().max() > 1e-6
