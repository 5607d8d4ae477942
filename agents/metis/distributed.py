"""Training at scale: the process group, DDP or FSDP, and the helpers the loop needs around them.

``metis-eval train`` runs unchanged under ``torchrun``: :func:`DistEnv.from_env` reads the
``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` variables torchrun sets (on one node or many), and
:func:`init_process_group` joins the group (``gloo`` on a CPU, ``nccl`` on CUDA). Without those
variables the run is a single process and nothing here touches ``torch.distributed``, so the
single-process loop stays exactly what it was (bit-exact resume on a CPU).

Why FSDP for ``paper`` (memory per parameter during training, fp32 master weights):
4 bytes of weights + 8 bytes of AdamW moments (``exp_avg`` and ``exp_avg_sq``) + 4 bytes of
gradients = 16 bytes. For the 6.02B-parameter ``paper`` MoT that is 24.1 GB of weights, 48.2 GB
of moments and 24.1 GB of gradients: 96.3 GB before a single activation, more than one 80 GB
H100 holds (bf16 autocast does not change it: autocast keeps fp32 weights and casts per op).
FSDP shards all three over the W ranks (96.3 / W GB each: 12 GB on 8 GPUs). ``tiny`` (4.2M
parameters, 67 MB) fits anywhere, and DDP, which keeps a full replica per rank and all-reduces
the gradients, is the simpler and faster choice there (see :func:`training_memory_bytes`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Iterator
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

SHARDINGS = ("auto", "ddp", "fsdp")
BYTES_PER_PARAM = {"weights": 4, "adam_moments": 8, "gradients": 4}
"""Training memory per parameter (fp32 master weights, AdamW's two moments, fp32 gradients)."""


@dataclasses.dataclass(frozen=True)
class DistEnv:
    """Where this process sits in the job.

    Attributes:
        rank: Global rank (0 writes logs and checkpoints).
        world_size: Number of processes W.
        local_rank: Rank on this node (picks the GPU).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def distributed(self) -> bool:
        """True when more than one process trains together."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """True on rank 0, the one that logs and writes."""
        return self.rank == 0

    @classmethod
    def from_env(cls, environ: dict[str, str] | None = None) -> DistEnv:
        """Read torchrun's variables (a single process when ``WORLD_SIZE`` is unset).

        Raises:
            ValueError: A variable that is not an integer, or a rank outside ``0..W-1``.
        """
        env = os.environ if environ is None else environ
        try:
            world = int(env.get("WORLD_SIZE", "1"))
            rank = int(env.get("RANK", "0"))
            local = int(env.get("LOCAL_RANK", str(rank)))
        except ValueError as err:
            raise ValueError(f"RANK, WORLD_SIZE and LOCAL_RANK: expected integers ({err})") from err
        if world < 1 or not 0 <= rank < world or local < 0:
            raise ValueError(f"RANK {rank}, WORLD_SIZE {world}, LOCAL_RANK {local}: expected 0 <= RANK < WORLD_SIZE")
        return cls(rank, world, local)


def training_memory_bytes(num_params: int, world_size: int = 1, sharded: bool = False) -> dict[str, float]:
    """Per-rank bytes of weights, AdamW moments and gradients (activations not included)."""
    share = world_size if sharded else 1
    parts = {name: num_params * b / share for name, b in BYTES_PER_PARAM.items()}
    return parts | {"total": sum(parts.values())}


def resolve_sharding(spec: str, preset: str) -> str:
    """``ddp`` or ``fsdp`` for ``--sharding``: ``auto`` is FSDP for ``paper``, DDP otherwise.

    Raises:
        ValueError: An unknown spec.
    """
    if spec not in SHARDINGS:
        raise ValueError(f"sharding: expected one of {', '.join(SHARDINGS)}, found {spec!r}")
    if spec == "auto":
        return "fsdp" if preset == "paper" else "ddp"
    return spec


def resolve_checkpointing(spec: str, preset: str) -> bool:
    """``--activation-checkpointing``: ``auto`` is on for ``paper`` (30 layers of 3072-wide tokens).

    Raises:
        ValueError: An unknown spec.
    """
    if spec not in ("auto", "on", "off"):
        raise ValueError(f"activation checkpointing: expected auto, on or off, found {spec!r}")
    return preset == "paper" if spec == "auto" else spec == "on"


def init_process_group(env: DistEnv, device: torch.device) -> torch.device:
    """Join the job's process group (once); returns the device this rank trains on.

    On CUDA each rank takes the GPU of its ``LOCAL_RANK``, so one command line serves every node.
    """
    if device.type == "cuda":
        device = torch.device("cuda", env.local_rank if env.distributed else (device.index or 0))
        torch.cuda.set_device(device)
    if env.distributed and not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        kwargs = {"device_id": device} if device.type == "cuda" else {}
        dist.init_process_group(backend, rank=env.rank, world_size=env.world_size, **kwargs)
    return device


def shutdown(env: DistEnv) -> None:
    """Leave the process group (a no-op for a single process)."""
    if env.distributed and dist.is_initialized():
        dist.destroy_process_group()


def barrier(env: DistEnv) -> None:
    """Wait for every rank (a no-op for a single process)."""
    if env.distributed:
        dist.barrier()


def mean_over_ranks(values: list[float], env: DistEnv, device: torch.device) -> list[float]:
    """The mean of each value over all ranks (for logging the global loss)."""
    if not env.distributed:
        return values
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t)
    return (t / env.world_size).tolist()


def broadcast_module(module: nn.Module, env: DistEnv, device: torch.device) -> None:
    """Copy rank 0's parameters and buffers into ``module`` on every rank (in place)."""
    if not env.distributed:
        return
    for tensor in [*module.parameters(), *module.buffers()]:
        moved = tensor.data.to(device)
        dist.broadcast(moved, src=0)
        tensor.data.copy_(moved.to(tensor.device))


def wrap(module: nn.Module, sharding: str, env: DistEnv, device: torch.device, blocks: list[nn.Module]) -> nn.Module:
    """The module to train: itself (one process), DDP, or FSDP2 with one unit per block.

    Args:
        module: The training module (its forward runs the model).
        sharding: ``ddp`` or ``fsdp``.
        env: The job.
        device: This rank's device.
        blocks: Transformer blocks to shard one by one under FSDP. A MoT layer calls their
            ``chunks``, ``qkv`` and ``finish`` methods directly (the shared attention sits between
            them), never ``forward``, so all three are registered as FSDP forward methods: each
            gathers the block's weights when it runs (three all-gathers per block and forward, the
            price of sharding per block without changing the model's code).
    """
    if not env.distributed:
        return module
    if sharding == "ddp":
        ids = [device.index] if device.type == "cuda" else None
        return nn.parallel.DistributedDataParallel(module, device_ids=ids)
    from torch.distributed.fsdp import fully_shard, register_fsdp_forward_method

    mesh = dist.device_mesh.init_device_mesh(device.type, (env.world_size,))
    for block in blocks:
        fully_shard(block, mesh=mesh)
        for name in ("chunks", "qkv", "finish"):
            register_fsdp_forward_method(block, name)
    fully_shard(module, mesh=mesh)
    return module


def no_sync(module: nn.Module, sync: bool) -> contextlib.AbstractContextManager:
    """Skip the gradient all-reduce of a micro-batch that is not the last of its step."""
    if sync:
        return contextlib.nullcontext()
    if isinstance(module, nn.parallel.DistributedDataParallel):
        return module.no_sync()
    if hasattr(module, "set_requires_gradient_sync"):  # FSDP2: reduce-scatter only on the last one
        return _fsdp_no_sync(module)
    return contextlib.nullcontext()


@contextlib.contextmanager
def _fsdp_no_sync(module: Any) -> Iterator[None]:
    module.set_requires_gradient_sync(False)
    try:
        yield
    finally:
        module.set_requires_gradient_sync(True)


def full_model_state(module: nn.Module) -> dict[str, torch.Tensor]:
    """Every rank calls this; the unsharded state dict on the CPU (a collective under FSDP)."""
    from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

    return get_model_state_dict(module, options=StateDictOptions(full_state_dict=True, cpu_offload=True))


def full_optimizer_state(module: nn.Module, optimizer: torch.optim.Optimizer) -> dict[str, Any]:
    """Every rank calls this; the unsharded optimizer state keyed by parameter name, on the CPU."""
    from torch.distributed.checkpoint.state_dict import StateDictOptions, get_optimizer_state_dict

    options = StateDictOptions(full_state_dict=True, cpu_offload=True)
    return get_optimizer_state_dict(module, optimizer, options=options)


def load_full_optimizer_state(module: nn.Module, optimizer: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """Scatter a full, name-keyed optimizer state (as :func:`full_optimizer_state` returns) to the shards."""
    from torch.distributed.checkpoint.state_dict import StateDictOptions, set_optimizer_state_dict

    set_optimizer_state_dict(module, optimizer, state, options=StateDictOptions(full_state_dict=True))
