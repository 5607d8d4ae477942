"""Metis training at scale, on the CPU: DDP and FSDP over gloo, gradient accumulation, rank-0 writes.

Real processes in a real process group (``torch.multiprocessing.start_processes``, the ``RANK`` /
``WORLD_SIZE`` / ``LOCAL_RANK`` / ``MASTER_*`` variables torchrun sets), each rank a fresh
process forked from the runs' fork server (:func:`metis_eval.runs.pool.worker_context`, torch
already imported there) rather than spawned: a spawned rank spends about 4 s of a 2-core
machine importing torch before it trains 3 steps. The tolerance: a run
with the same global batch on 1 or 2 processes, or in 1 or 2 micro-batches, trains on the same
samples with the same noise, but its gradient is a mean summed in a different order (an
all-reduce of two halves, or two accumulated halves), so float32 results differ by rounding:
about 1e-7 relative per step, amplified a little by AdamW's normalisation. We assert a max
absolute parameter difference below 1e-5 after 3 steps (the parameters are O(0.1)).
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from agents.metis.checkpoint import load_checkpoint
from agents.metis.config import preset
from agents.metis.distributed import DistEnv, resolve_sharding, training_memory_bytes
from agents.metis.model import MetisModel, count_parameters
from agents.metis.train import TrainingData, TrainOptions, check_batch, train
from metis_eval.runs.pool import worker_context

pytestmark = pytest.mark.slow

CONFIG = preset("tiny", depth=2)  # the FAST config of test_training.py
TOLERANCE = 1e-5  # max abs parameter difference; see the module docstring
OPTIONS = TrainOptions(steps=3, batch_size=4, codec_steps=2, save_every=2, warmup_steps=1, lr=1e-3)


def _data(n: int = 16) -> TrainingData:
    """Synthetic clips (no rendering: the test is about the loop, not the data)."""
    rng = np.random.default_rng(0)
    return TrainingData(
        frames=rng.integers(0, 256, (n, 1 + CONFIG.num_future_frames, 64, 64, 3), dtype=np.uint8),
        poses=rng.normal(size=(n, 8, 3)),
        velocity=rng.normal(size=(n, 2)),
        acceleration=rng.normal(size=(n, 2)),
        command=rng.integers(0, 4, n).astype(np.int64),
        scene_ids=np.array([f"scene-{i % 4}" for i in range(n)]),
    )


def _worker(rank: int, world: int, port: int, out: str, log: str, options: dict, resume: bool) -> None:
    """One rank: torchrun's variables, then the unchanged ``train``; records which files it wrote."""
    os.environ.update(
        RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port)
    )
    torch.set_num_threads(1)  # every run of the comparison uses the same thread count
    from agents.metis import train as training

    calls: list[str] = []
    write_state, save_checkpoint = training._write_state, training.save_checkpoint
    training._write_state = lambda *a, **k: (calls.append("state"), write_state(*a, **k))[1]
    training.save_checkpoint = lambda *a, **k: (calls.append("checkpoint"), save_checkpoint(*a, **k))[1]
    policy = training.train(_data(), CONFIG, TrainOptions(**options), out, resume=resume)
    name = f"rank-{rank}{'-resumed' if resume else ''}.json"
    Path(log, name).write_text(json.dumps({"calls": calls, "metadata": policy.metadata}))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spawn(world: int, tmp: Path, name: str, options: TrainOptions, resume: bool = False) -> tuple[dict, list[dict]]:
    """Train on ``world`` new processes; (the saved MoT state, each rank's log)."""
    out, log = tmp / name, tmp / f"{name}-log"
    log.mkdir(parents=True, exist_ok=True)
    args = (world, _free_port(), str(out), str(log), dataclasses.asdict(options), resume)
    worker_context()  # the fork server, started with torch imported (see the module docstring)
    mp.start_processes(_worker, args=args, nprocs=world, join=True, start_method="forkserver")
    suffix = "-resumed" if resume else ""
    logs = [json.loads((log / f"rank-{r}{suffix}.json").read_text()) for r in range(world)]
    return load_checkpoint(out).model.state_dict(), logs


def _single(tmp: Path, options: TrainOptions) -> dict:
    """The one-process reference, trained in this process at the ranks' thread count; its MoT state.

    One rank joins no process group, so a spawned process would run the same code after seconds
    of imports.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train(_data(), CONFIG, options, tmp / "single")
    finally:
        torch.set_num_threads(threads)
    return load_checkpoint(tmp / "single").model.state_dict()


def _max_diff(a: dict, b: dict) -> float:
    return max((a[k] - b[k]).abs().max().item() for k in a)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same global batch of 8: one process with batch 8, two DDP processes with batch 4 each."""
    tmp = tmp_path_factory.mktemp("ddp")
    single = _single(tmp, dataclasses.replace(OPTIONS, batch_size=8))
    ddp = _spawn(2, tmp, "ddp", OPTIONS)
    return single, ddp


def test_ddp_on_two_processes_matches_one_process_with_the_same_global_batch(runs):
    single, (ddp, logs) = runs
    diff = _max_diff(single, ddp)
    assert 0 <= diff < TOLERANCE, diff
    meta = logs[0]["metadata"]
    assert meta["world_size"] == 2 and meta["global_batch"] == 8 and meta["sharding"] == "ddp"
    assert meta["samples_per_s"] > 0


def test_only_rank_0_writes_the_state_and_the_checkpoint(runs):
    _, (_, logs) = runs
    # a state save at step 2 (a checkpoint inside it), then the final checkpoint
    assert logs[0]["calls"] == ["state", "checkpoint", "checkpoint"]
    assert logs[1]["calls"] == []


def test_fsdp_with_activation_checkpointing_matches_and_resumes_bit_exactly(runs, tmp_path):
    single, _ = runs
    options = dataclasses.replace(OPTIONS, sharding="fsdp", activation_checkpointing="on")
    fsdp, logs = _spawn(2, tmp_path, "fsdp", options)
    assert _max_diff(single, fsdp) < TOLERANCE
    assert logs[0]["metadata"]["sharding"] == "fsdp" and logs[0]["metadata"]["activation_checkpointing"]
    assert logs[0]["calls"] == ["state", "checkpoint", "checkpoint"] and logs[1]["calls"] == []
    # resume from the state saved at step 2 (gathered from the shards): the same final weights,
    # bit for bit, since gloo's sums on a CPU repeat exactly for the same world size
    resumed, logs = _spawn(2, tmp_path, "fsdp", options, resume=True)
    assert logs[0]["metadata"]["resumed_from_step"] == 2
    assert all(torch.equal(fsdp[k], resumed[k]) for k in fsdp)


def test_grad_accum_2_equals_one_batch_twice_as_large(tmp_path):
    options = dataclasses.replace(OPTIONS, save_every=0)
    big = train(_data(), CONFIG, dataclasses.replace(options, batch_size=8), tmp_path / "big")
    accum = train(_data(), CONFIG, dataclasses.replace(options, batch_size=4, grad_accum=2), tmp_path / "accum")
    diff = _max_diff(big.model.state_dict(), accum.model.state_dict())
    assert 0 <= diff < TOLERANCE, diff
    assert accum.metadata["global_batch"] == 8 and accum.metadata["samples_per_s"] > 0


def test_a_global_batch_larger_than_the_data_is_refused():
    with pytest.raises(ValueError, match=r"global batch 32 \(batch_size 8 x grad_accum 2 x world size 2\)"):
        check_batch(TrainOptions(batch_size=8, grad_accum=2), 16, 2)
    check_batch(TrainOptions(batch_size=64), 16, 1)  # one process: the whole data, as before


def test_the_environment_and_the_sharding_choice():
    assert DistEnv.from_env({}) == DistEnv(0, 1, 0)
    env = DistEnv.from_env({"RANK": "3", "WORLD_SIZE": "8", "LOCAL_RANK": "1"})
    assert env.distributed and not env.is_main and env.local_rank == 1
    with pytest.raises(ValueError, match="RANK 8, WORLD_SIZE 8"):
        DistEnv.from_env({"RANK": "8", "WORLD_SIZE": "8"})
    assert resolve_sharding("auto", "paper") == "fsdp" and resolve_sharding("auto", "tiny") == "ddp"
    with pytest.raises(ValueError, match="sharding: expected one of auto, ddp, fsdp"):
        resolve_sharding("zero3", "tiny")


def test_paper_training_state_does_not_fit_one_gpu():
    with torch.device("meta"):
        params = count_parameters(MetisModel(preset("paper")))
    one = training_memory_bytes(params)
    assert one["total"] / 1e9 > 80  # 16 bytes a parameter: about 96 GB before activations
    assert training_memory_bytes(params, world_size=8, sharded=True)["total"] / 1e9 < 15
