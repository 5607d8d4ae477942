"""Metis inference latency: action-only versus with-video, steps 1/2/5/10, cache on/off, batch 1 and 8.

Usage: python benchmarks/bench_metis.py [--checkpoint DIR] [--repeats 15] [--threads 2]

Everything runs on the same weights (the shipped tiny checkpoint by default), in one process,
side by side. Each configuration is timed ``--repeats`` times after two warm-up calls; the
median is reported. A timed call is a whole plan from a camera frame: current-frame encoding
with the codec, the context, and K Euler steps (plus, with video, denoising the future latents;
decoding them to pixels is timed separately, as it is only needed to look at them).
"""

from __future__ import annotations

import argparse
import datetime
import platform
import statistics
import time

import numpy as np
import torch

from agents.metis.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint


def _inputs(policy, batch: int):
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (batch, 128, 128, 3), dtype=np.uint8)
    velocity = np.tile([[10.0, 0.0]], (batch, 1))
    acceleration = np.zeros((batch, 2))
    command = np.ones(batch, dtype=np.int64)
    return images, velocity, acceleration, command, ["Go straight."] * batch


def plan_once(policy, inputs, steps: int, with_video: bool, cache: bool):
    images, velocity, acceleration, command, text = inputs
    batch = len(images)
    current = policy.encode_current(images)
    ctx = policy.context(velocity, acceleration, command, text)
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(batch, 1, 8, 3, generator=g)
    video = torch.randn(policy.video_noise_shape(batch), generator=g) if with_video else None
    return policy.plan(current, ctx, noise, steps, cache=cache, with_video=with_video, video_noise=video)


def median_ms(fn, repeats: int) -> float:
    for _ in range(2):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    policy = load_checkpoint(args.checkpoint)
    print(
        f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, {args.threads} threads, "
        f"{datetime.date.today()}, checkpoint {args.checkpoint}"
    )
    print(
        "| batch | steps | action-only ms (cache) | action-only ms (no cache) | with-video ms (cache) | "
        "with-video ms (no cache) | with-video / action-only | K / K=1 (action-only, cache) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for batch in (1, 8):
        inputs = _inputs(policy, batch)
        base = None
        for steps in (1, 2, 5, 10):
            row = {}
            for video in (False, True):
                for cache in (True, False):
                    row[video, cache] = median_ms(
                        lambda i=inputs, k=steps, v=video, c=cache: plan_once(policy, i, k, v, c), args.repeats
                    )
            base = base or row[False, True]
            print(
                f"| {batch} | {steps} | {row[False, True]:.1f} | {row[False, False]:.1f} | {row[True, True]:.1f} | "
                f"{row[True, False]:.1f} | {row[True, True] / row[False, True]:.2f}x | {row[False, True] / base:.2f}x |"
            )
    out = plan_once(policy, _inputs(policy, 1), 10, True, True)
    current = policy.encode_current(_inputs(policy, 1)[0])
    decode = median_ms(lambda: policy.decode(current, out.future), args.repeats)
    print(f"\ndecoding the predicted 8 future frames to pixels (batch 1): {decode:.1f} ms")


if __name__ == "__main__":
    main()
