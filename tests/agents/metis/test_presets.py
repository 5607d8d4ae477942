"""The presets: the paper configuration instantiated on the meta device, parameter names of Wan."""

import torch

from agents.metis.codec import CausalCodec
from agents.metis.config import preset
from agents.metis.model import MetisModel, count_parameters


def test_paper_preset_has_six_billion_parameters():
    with torch.device("meta"):
        model = MetisModel(preset("paper"))
    total = count_parameters(model)
    assert abs(total - 6.0e9) / 6.0e9 < 0.03, total
    # the split of METIS_MODEL.md section 5: a 5B video expert (Wan2.2-TI2V-5B) and a ~1B action expert
    assert abs(count_parameters(model.video) - 5.0e9) / 5.0e9 < 0.02
    assert abs(count_parameters(model.action) - 1.02e9) / 1.02e9 < 0.03
    assert all(p.device.type == "meta" for p in model.parameters())


def test_paper_video_expert_uses_wan_parameter_names_and_shapes():
    with torch.device("meta"):
        model = MetisModel(preset("paper"))
    shapes = {k: tuple(v.shape) for k, v in model.video.state_dict().items()}
    expected = {
        "patch_embedding.weight": (3072, 48, 1, 2, 2),
        "text_embedding.0.weight": (3072, 4096),
        "text_embedding.2.weight": (3072, 3072),
        "time_embedding.0.weight": (3072, 256),
        "time_projection.1.weight": (6 * 3072, 3072),
        "blocks.0.self_attn.q.weight": (3072, 3072),
        "blocks.0.self_attn.norm_q.weight": (3072,),
        "blocks.0.cross_attn.k.weight": (3072, 3072),
        "blocks.0.norm3.weight": (3072,),
        "blocks.0.ffn.0.weight": (14336, 3072),
        "blocks.0.ffn.2.weight": (3072, 14336),
        "blocks.0.modulation": (1, 6, 3072),
        "blocks.29.self_attn.o.weight": (3072, 3072),
        "head.head.weight": (48 * 4, 3072),
        "head.modulation": (1, 2, 3072),
    }
    for name, shape in expected.items():
        assert shapes.get(name) == shape, name
    assert "blocks.30.self_attn.q.weight" not in shapes
    action = {k: tuple(v.shape) for k, v in model.action.state_dict().items()}
    assert action["blocks.0.self_attn.q.weight"] == (3072, 1024)  # the action expert projects 1024 -> W = 3072
    assert action["blocks.0.self_attn.o.weight"] == (1024, 3072)
    assert action["action_encoder.weight"] == (1024, 3)
    assert action["head.weight"] == (3, 1024)


def test_tiny_preset_fits_the_checkpoint_budget():
    config = preset("tiny")
    model = MetisModel(config)
    weights = count_parameters(model) + count_parameters(CausalCodec(config)) + config.text_vocab * config.text_dim
    assert weights * 4 <= 25 * 2**20, weights
    assert config.tokens_per_frame == 16 and config.num_future_tokens == 32
