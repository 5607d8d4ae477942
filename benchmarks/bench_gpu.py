"""Metis on a GPU: action-only vs with-video latency (steps 1/2/5/10, batch 1 and 8) and training step time.

Usage (one GPU, the paper preset's random weights in bf16 at 640x768):

    python benchmarks/bench_gpu.py

Usage (the same code at reduced width on the CPU, to show it runs):

    python benchmarks/bench_gpu.py --device cpu --dtype float32 --width-scale 0.0625 --depth 2

Everything runs in one process and prints one markdown report: the device name, the model
sizes, a latency table and a training-step table. Latency is the MoT's part of a plan, the part
the paper's claims are about: from the current frame's latent and the context tokens to the
denoised actions (action-only: ``sample_actions``, one cached prefill of the current frame then
K action-expert steps) or to the actions and the future latents (``sample_with_video``), through
the model's own inference functions. The codec and the text encoder are left out (they cost the
same in both modes). Each cell is the median of ``--repeats`` timed calls after two warm-ups,
with the device synchronised around each call. The training step is ``agents.metis.train.
model_step`` (flow-matching loss, backward, clip, AdamW step) on random tensors of the real
shapes. A configuration that runs out of GPU memory is retried with half the depth (the table
says which depth ran); any other failure is printed in its cell, so one run reports everything.

Targets (issue 16): with-video / action-only >= 12x at the same steps and batch, and 10 action-only
steps <= 1.5x one step (the cached current frame dominates).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import platform
import statistics
import time
import types
from collections.abc import Callable

import numpy as np
import torch

from agents.metis.config import MetisConfig, preset
from agents.metis.model import MetisModel, count_parameters
from agents.metis.sampling import sample_actions, sample_with_video
from agents.metis.train import TrainOptions, make_optimizer, model_step

STEPS = (1, 2, 5, 10)
BATCHES = (1, 8)
TARGET_VIDEO_RATIO = 12.0
TARGET_STEP_RATIO = 1.5


def scaled(name: str, width_scale: float = 1.0, depth: int | None = None) -> MetisConfig:
    """Preset ``name`` with every width times ``width_scale`` (image size kept) and ``depth`` layers.

    Heads shrink with the width (head size kept, down to 16), so attention cost scales as it
    would; the input size and so the token counts stay the preset's.
    """
    base = preset(name)
    if width_scale == 1.0 and depth is None:
        return base

    def size(value: int) -> int:  # multiples of 8 keep matmuls on their fast paths
        return max(8, round(value * width_scale / 8) * 8)

    head_dim = max(16, round(base.head_dim * min(1.0, width_scale * 4) / 2) * 2)
    heads = max(1, round(base.num_heads * base.head_dim * width_scale / head_dim))
    return dataclasses.replace(
        base,
        preset=f"{name} x{width_scale:g}",
        depth=depth or base.depth,
        num_heads=heads,
        head_dim=head_dim,
        video_dim=size(base.video_dim),
        video_ffn=size(base.video_ffn),
        action_dim=size(base.action_dim),
        action_ffn=size(base.action_ffn),
        text_dim=size(base.text_dim),
        freq_dim=size(base.freq_dim),
    )


def build(config: MetisConfig, device: torch.device, dtype: torch.dtype, train: bool = False) -> MetisModel:
    """The MoT with random (seeded) weights on ``device`` in ``dtype``."""
    torch.manual_seed(0)
    model = MetisModel(config).to(device=device, dtype=dtype)
    return model.train(train)


def inputs(config: MetisConfig, batch: int, device: torch.device, dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """Random tensors of one plan's shapes: current latent, context, action and video noise."""
    g = torch.Generator().manual_seed(0)
    h, w = config.latent_size
    c = config.latent_channels

    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=g).to(device=device, dtype=dtype)

    return {
        "current": randn(batch, c, 1, h, w),
        "ctx": randn(batch, config.text_len + 1, config.text_dim),
        "noise": randn(batch, config.num_waypoints, config.action_channels),
        "video": randn(batch, c, config.latent_frames - 1, h, w),
    }


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def median_ms(fn: Callable[[], object], device: torch.device, repeats: int) -> float:
    """Median wall time of ``fn`` in ms, after two warm-up calls."""
    for _ in range(2):
        fn()
    times = []
    for _ in range(repeats):
        synchronize(device)
        start = time.perf_counter()
        fn()
        synchronize(device)
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def _is_oom(err: BaseException) -> bool:
    oom = getattr(torch.cuda, "OutOfMemoryError", ())
    return (bool(oom) and isinstance(err, oom)) or "out of memory" in str(err).lower()


def _free(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.empty_cache()


def latency(model: MetisModel, config, device, dtype, batch: int, steps: int, repeats: int) -> dict[str, float]:
    """Action-only and with-video ms of one plan (the MoT's part) at ``batch`` and ``steps``."""
    x = inputs(config, batch, device, dtype)
    action_only = median_ms(lambda: sample_actions(model, x["current"], x["ctx"], x["noise"], steps), device, repeats)
    with_video = median_ms(
        lambda: sample_with_video(model, x["current"], x["ctx"], x["noise"], x["video"], steps), device, repeats
    )
    return {"action_only": action_only, "with_video": with_video}


def latency_table(config: MetisConfig, device, dtype, repeats: int) -> tuple[list[dict], str]:
    """Every (batch, steps) cell; a failed cell carries its error. Also the depth that ran."""
    model, config = _fitting(lambda c: build(c, device, dtype), config, device)
    params = count_parameters(model)
    rows = []
    for batch in BATCHES:
        for steps in STEPS:
            row = {"batch": batch, "steps": steps}
            try:
                row |= latency(model, config, device, dtype, batch, steps, repeats)
            except Exception as err:  # one failed cell must not lose the others
                row["error"] = f"{type(err).__name__}: {err}"[:160]
                _free(device)
            rows.append(row)
    del model
    _free(device)
    return rows, f"{config.preset}, depth {config.depth}, {params:,} parameters"


def _fitting(make: Callable[[MetisConfig], object], config: MetisConfig, device):
    """``make(config)``, halving the depth while the GPU runs out of memory."""
    while True:
        try:
            return make(config), config
        except Exception as err:
            if not _is_oom(err) or config.depth == 1:
                raise
            _free(device)
            config = dataclasses.replace(config, depth=max(1, config.depth // 2))


class _RandomBatches:
    """``model_step``'s batch source: random clips, actions, text and ego tensors of the real shapes."""

    def __init__(self, config: MetisConfig, batch: int, device, dtype) -> None:
        g = torch.Generator().manual_seed(1)
        h, w = config.latent_size

        def randn(*shape: int) -> torch.Tensor:
            return torch.randn(*shape, generator=g).to(device=device, dtype=dtype)

        self.latents = randn(batch, config.latent_channels, config.latent_frames, h, w)
        self.actions = randn(batch, config.num_waypoints, config.action_channels)
        self.text = randn(batch, config.text_len, config.text_dim)
        self.ego = randn(batch, config.ego_dim)

    def __call__(self, index: np.ndarray):
        idx = torch.from_numpy(index).to(self.latents.device)
        return self.latents[idx], self.actions[idx], self.text[idx], self.ego[idx]


def train_step_ms(config: MetisConfig, device, dtype, batch: int, repeats: int) -> tuple[float, int]:
    """Median ms of one ``model_step`` (loss, backward, clip, AdamW) at ``batch``, and the parameters."""
    model = build(config, device, dtype, train=True)
    params = count_parameters(model)
    policy = types.SimpleNamespace(model=model, config=config)  # all model_step reads of a policy
    options = TrainOptions(steps=repeats + 2, batch_size=batch, warmup_steps=1, codec_steps=0)
    optimizer = make_optimizer(policy, options)
    batches = _RandomBatches(config, batch, device, dtype)
    counter = iter(range(10**9))
    ms = median_ms(lambda: model_step(policy, batches, optimizer, next(counter), options), device, repeats)
    return ms, params  # the model and its optimizer go with this frame; the caller frees the cache


def train_table(configs: list[MetisConfig], device, dtype, batch: int, repeats: int) -> list[dict]:
    """One row per config: the depth that fitted, its parameters, and its step time (or error)."""
    rows = []
    for config in configs:
        try:
            (ms, params), ran = _fitting(lambda c: train_step_ms(c, device, dtype, batch, repeats), config, device)
            rows.append({"config": ran.preset, "depth": ran.depth, "params": params, "ms": ms})
            _free(device)
        except Exception as err:  # the report still prints the other rows
            rows.append({"config": config.preset, "depth": config.depth, "error": f"{type(err).__name__}: {err}"[:160]})
            _free(device)
    return rows


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"CPU ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def _cell(row: dict, key: str) -> str:
    return f"{row[key]:.1f}" if key in row else "failed"


def report(latencies: list[dict], model: str, trains: list[dict], device, dtype, batch: int) -> str:
    """The markdown report: header, latency table, targets, training table."""
    lines = [
        f"Metis on {device_name(device)}, {str(dtype).removeprefix('torch.')}, torch {torch.__version__}, "
        f"{datetime.date.today().isoformat()}",
        "",
        f"Latency of one plan, MoT only ({model}), ms (median):",
        "",
        "| batch | steps | action-only | with-video | with-video / action-only |",
        "|---:|---:|---:|---:|---:|",
    ]
    for row in latencies:
        ratio = f"{row['with_video'] / row['action_only']:.1f}x" if "error" not in row else row["error"]
        lines.append(
            f"| {row['batch']} | {row['steps']} | {_cell(row, 'action_only')} | {_cell(row, 'with_video')} | {ratio} |"
        )
    lines += ["", *_targets(latencies), "", f"Training step (model_step, batch {batch}), ms (median):", ""]
    lines += ["| config | depth | parameters | step ms |", "|---|---:|---:|---:|"]
    for row in trains:
        params = f"{row['params']:,}" if "params" in row else "-"
        lines.append(f"| {row['config']} | {row['depth']} | {params} | {row.get('error') or _cell(row, 'ms')} |")
    return "\n".join(lines)


def _targets(latencies: list[dict]) -> list[str]:
    """One line per target and batch: measured value and whether it is met."""
    out = []
    for batch in BATCHES:
        cells = {r["steps"]: r for r in latencies if r["batch"] == batch and "error" not in r}
        if 1 not in cells or 10 not in cells:
            out.append(f"- batch {batch}: targets not evaluated (a cell failed)")
            continue
        video = min(r["with_video"] / r["action_only"] for r in cells.values())
        steps = cells[10]["action_only"] / cells[1]["action_only"]
        out.append(
            f"- batch {batch}: with-video / action-only >= {TARGET_VIDEO_RATIO:g}x: {video:.1f}x (lowest over steps) "
            f"{'met' if video >= TARGET_VIDEO_RATIO else 'NOT met'}; action-only 10 steps / 1 step "
            f"<= {TARGET_STEP_RATIO:g}x: {steps:.2f}x {'met' if steps <= TARGET_STEP_RATIO else 'NOT met'}"
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda", help="cuda (default), cuda:N or cpu")
    parser.add_argument("--dtype", default="bfloat16", choices=("bfloat16", "float16", "float32"))
    parser.add_argument("--width-scale", type=float, default=1.0, help="Scale every width (1: the presets')")
    parser.add_argument("--depth", type=int, default=None, help="Layers of the paper config (default: 30)")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--train-batch", type=int, default=1)
    parser.add_argument("--threads", type=int, default=None, help="CPU threads (default: torch's)")
    args = parser.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error("no CUDA GPU visible; run with --device cpu --width-scale 0.0625 --depth 2 to try it on a CPU")
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    paper = scaled("paper", args.width_scale, args.depth)
    latencies, model = latency_table(paper, device, dtype, args.repeats)
    trains = train_table([preset("tiny"), paper], device, dtype, args.train_batch, args.repeats)
    print(report(latencies, model, trains, device, dtype, args.train_batch))


if __name__ == "__main__":
    main()
