"""Metis inference latency: action-only versus with-video, steps 1/2/5/10, cache on/off, batch 1 and 8.

Usage: python benchmarks/bench_metis.py [--checkpoint DIR] [--repeats 15] [--threads 2]
       python benchmarks/bench_metis.py --agent-plans DIR [DIR ...] [--repeats 5]

Everything runs on the same weights (the shipped tiny checkpoint by default), in one process,
side by side. Each configuration is timed ``--repeats`` times after two warm-up calls; the
median is reported. A timed call is a whole plan from a camera frame: current-frame encoding
with the codec, the context, and K Euler steps (plus, with video, denoising the future latents;
decoding them to pixels is timed separately, as it is only needed to look at them).

``--agent-plans`` times instead what a run pays per plan: ``MetisAgent.act_batch`` at the agent's
defaults (5 steps, best-of-12 by medoid, batches of 8) on the t0 observation of every ``mini`` scene, for each
checkpoint given, in one process, the checkpoints interleaved round by round so that a drift in
the machine's speed falls on all of them alike; the median over scenes and rounds is reported.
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


def mini_observations() -> list:
    """The t0 observation (front camera, ego status, history) of every ``mini`` scene."""
    from metis_eval.env import core
    from metis_eval.env.config import EnvConfig
    from scenarios.suites import load_suite

    suite, config = load_suite("mini"), EnvConfig()
    observations = []
    for scene_id in suite.scene_ids:
        scenario = suite.load(scene_id)
        observations.append(core.observe(core.reset(scenario, config), core.Sensors(scenario, config)))
    return observations


def agent_plan_ms(checkpoints: list[str], repeats: int) -> dict[str, float]:
    """Median ms per plan of ``MetisAgent.act_batch`` at the defaults per checkpoint, interleaved round by round.

    The observations go in groups of the agent's ``micro_batch`` (8), as a run's batches do (a
    single ``act`` pads its one observation to that size and costs as much as eight).
    """
    from agents.metis.agent import MetisAgent

    observations = mini_observations()
    agents = {c: MetisAgent(checkpoint=c) for c in checkpoints}
    times: dict[str, list[float]] = {c: [] for c in checkpoints}
    for round_ in range(repeats + 1):  # round 0 warms up
        for checkpoint, agent in agents.items():
            size = agent.micro_batch  # a run plans its scenes in batches; act() alone pads 1 to this
            for i in range(0, len(observations), size):
                group = observations[i : i + size]
                start = time.perf_counter()
                agent.act_batch(group)
                if round_:
                    times[checkpoint].append((time.perf_counter() - start) / len(group))
    return {c: 1000 * statistics.median(t) for c, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--agent-plans", nargs="+", metavar="DIR", help="time MetisAgent.act per checkpoint")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.agent_plans:
        print(
            f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, {args.threads} threads, "
            f"{datetime.date.today()}, MetisAgent.act_batch at its defaults, batches of 8 mini t0 observations"
        )
        print("| checkpoint | ms per plan (median) |\n|---|---|")
        for checkpoint, ms in agent_plan_ms(args.agent_plans, args.repeats).items():
            print(f"| {checkpoint} | {ms:.1f} |")
        return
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
