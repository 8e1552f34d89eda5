"""How the trainer prepares a model and its batches: seeding, which parameters train, the fast-step
switches, the compiled submodules of the training step, and batches moved to the device."""

from __future__ import annotations

import random
from contextlib import contextmanager

import numpy as np
import torch
from torch import nn


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def freeze(model: nn.Module, frozen: tuple[str, ...]) -> list[str]:
    """Set requires_grad=False on parameters under the `frozen` prefixes; return trained names."""
    names = []
    for n, p in model.named_parameters():
        if any(n.startswith(prefix) for prefix in frozen):
            p.requires_grad_(False)
        elif p.requires_grad:
            names.append(n)
    if not names:
        raise ValueError(f"nothing to train: every parameter is frozen (frozen prefixes {frozen})")
    return names


# The model's fast-step switches (class attributes, True by default): the predictor's query
# stacks once per batch (JointPredictor.shared_queries), RoPE's fused rotation
# (AxialRoPE.fused_rotation), attention as matmuls on CPU (Attention.math_attention). Off, the
# model computes as first written.
FAST_SWITCHES = ("shared_queries", "fused_rotation", "math_attention")


def set_fast_step(model: nn.Module, on: bool) -> None:
    """Switch the model's fast-step paths (TrainConfig.fast_step) on every submodule that has one."""
    for m in model.modules():
        for name in FAST_SWITCHES:
            if hasattr(type(m), name):
                setattr(m, name, bool(on))


COMPILED = ("predictor", "fusion", "dit")  # the submodules TrainConfig.compile compiles


def compile_for_training(model: nn.Module) -> dict[str, nn.Module]:
    """torch.compile'd twins of the model's COMPILED submodules (the same parameters), swapped in
    for the training step only (`swapped_in`): validation, sampling and saving see the eager modules."""
    return {n: torch.compile(getattr(model, n), dynamic=False) for n in COMPILED
            if isinstance(getattr(model, n, None), nn.Module)}


@contextmanager
def swapped_in(model: nn.Module, modules: dict[str, nn.Module]):
    """`model`'s submodules replaced by `modules` (by name) inside the block."""
    if not modules:
        yield
        return
    orig = {n: model._modules[n] for n in modules}
    model._modules.update(modules)
    try:
        yield
    finally:
        model._modules.update(orig)


def to_device(batch, device: torch.device):
    """A batch (tensor, dict, list or tuple of tensors) on `device`; anything else as it is."""
    if torch.is_tensor(batch):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)) and batch and torch.is_tensor(batch[0]):
        return type(batch)(to_device(v, device) for v in batch)
    return batch
