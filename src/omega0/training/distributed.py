"""Distributed training through PyTorch's own stack, launched by `torchrun`.

DDP for Stages 2-3 (the trained parts are small; frozen encoders are not in DDP's buckets),
FSDP2 (`torch.distributed.fsdp.fully_shard`) for the Stage-1 VLM. One process per device;
NCCL on CUDA, gloo on CPU. Rank 0 alone logs and writes checkpoints.

`LossModule` turns `model.compute_loss(batch)` into a `forward`, because DDP and FSDP hook
`forward`: calling another method on the wrapped model would skip the gradient all-reduce.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistEnv:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str | None = None) -> DistEnv:
    """Read torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK) and join the process group."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() and device != "cpu"
    dev = torch.device(f"cuda:{local}") if use_cuda else torch.device(device or "cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo", rank=rank, world_size=world)
        log.info("joined process group: rank %d of %d on %s", rank, world, dev)
    return DistEnv(rank=rank, world_size=world, local_rank=local, device=dev)


def cleanup_distributed() -> None:
    """Destroy the process group (gloo may abort at interpreter exit otherwise)."""
    if dist.is_available() and dist.is_initialized():
        try:
            dist.barrier()
        finally:
            dist.destroy_process_group()


class LossModule(nn.Module):
    """forward(batch) = model.compute_loss(batch): the entry point DDP/FSDP can hook."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch):
        return self.model.compute_loss(batch)


# Methods of an FSDP-sharded model that run its forward (and so need the root's unshard hooks).
FSDP_METHODS = ("compute_loss", "evaluate_actions", "generate_actions", "features")


def wrap(model: nn.Module, strategy: str, env: DistEnv) -> nn.Module:
    """A LossModule around `model`, wrapped for `strategy` ("none", "ddp" or "fsdp")."""
    loss_module = LossModule(model)
    if strategy == "none" or not env.distributed:
        return loss_module
    if strategy == "ddp":
        from torch.nn.parallel import DistributedDataParallel as DDP  # lazy: torch only where tensors are needed

        ids = [env.device.index] if env.device.type == "cuda" else None
        return DDP(loss_module, device_ids=ids, find_unused_parameters=False)
    if strategy == "fsdp":
        # lazy: torch only where tensors are needed
        from torch.distributed.fsdp import fully_shard, register_fsdp_forward_method

        # Shard every transformer block, then the model itself as the root; frozen parameters
        # are sharded too (they receive no gradients). The root's hooks run around
        # compute_loss and the evaluation verbs, so they see unsharded weights.
        blocks = [m for m in model.modules() if _is_block(m)]
        for m in blocks:
            fully_shard(m)
        fully_shard(model)
        for method in FSDP_METHODS:
            if callable(getattr(model, method, None)):
                register_fsdp_forward_method(model, method)
        log.info("FSDP2: sharded %d blocks + root", len(blocks))
        return loss_module
    raise ValueError(f"unknown distributed strategy {strategy!r} (none, ddp, fsdp)")


def _is_block(m: nn.Module) -> bool:
    name = type(m).__name__
    return name.endswith("DecoderLayer") or name.endswith("EncoderLayer") or name.endswith("Block")


def unwrap(wrapped: nn.Module) -> nn.Module:
    """The user's model inside LossModule / DDP."""
    m = wrapped.module if hasattr(wrapped, "module") and not isinstance(wrapped, LossModule) else wrapped
    return m.model if isinstance(m, LossModule) else m


def all_mean(values: list[float], env: DistEnv) -> list[float]:
    """Average floats over ranks (identity on one process)."""
    if not env.distributed:
        return values
    t = torch.tensor(values, dtype=torch.float64, device=env.device if env.device.type == "cuda" else "cpu")
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return (t / env.world_size).tolist()


def any_rank(flag: bool, env: DistEnv) -> bool:
    """True on every rank if `flag` is true on any (ranks must agree to stop together)."""
    if not env.distributed:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=env.device if env.device.type == "cuda" else "cpu")
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)
