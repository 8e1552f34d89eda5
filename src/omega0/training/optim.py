"""Optimization: AdamW, linear warm-up + cosine decay, and an EMA of the trained weights."""

from __future__ import annotations

import contextlib
import math

import torch
from torch import nn

from omega0.training.config import TrainConfig


def build_optimizer(params: list[tuple[str, nn.Parameter]], cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over the trainable parameters; no weight decay on biases, norms and embeddings-like 1-D tensors."""
    decay = [p for n, p in params if p.ndim >= 2]
    no_decay = [p for n, p in params if p.ndim < 2]
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}]
    if no_decay:
        groups.append({"params": no_decay, "weight_decay": 0.0})
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=tuple(cfg.betas), eps=1e-8, **optimizer_kernel(params, cfg))


def optimizer_kernel(params: list[tuple[str, nn.Parameter]], cfg: TrainConfig) -> dict:
    """AdamW's implementation: the fused kernel on the fast step (one pass over every tensor;
    5.6x faster than the per-tensor loop for the `sim` policy's 200 tensors on this CPU), the
    per-tensor loop on the reference step and for sharded (DTensor) parameters."""
    fusable = all(not hasattr(p, "device_mesh") and p.device.type in ("cpu", "cuda") and p.is_floating_point()
                  for _, p in params)
    return {"fused": True} if getattr(cfg, "fast_step", False) and fusable else {"foreach": False}


class WarmupCosine:
    """lr multiplier: linear from 1/(warmup+1) to 1 over `warmup` steps, then cosine to `min_ratio`.

    A plain callable class (not a lambda) so that the scheduler it drives stays picklable-free:
    LambdaLR.state_dict() stores only the step count, and the schedule is rebuilt from the config.
    """

    def __init__(self, warmup: int, total: int, min_ratio: float) -> None:
        self.warmup, self.total, self.min_ratio = warmup, max(total, 1), min_ratio

    def __call__(self, step: int) -> float:
        if step < self.warmup:
            return (step + 1) / (self.warmup + 1)
        span = max(self.total - self.warmup, 1)
        progress = min((step - self.warmup) / span, 1.0)
        return self.min_ratio + (1.0 - self.min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: TrainConfig) -> torch.optim.lr_scheduler.LambdaLR:
    return torch.optim.lr_scheduler.LambdaLR(optimizer, WarmupCosine(cfg.warmup_steps, cfg.steps, cfg.min_lr_ratio))


def relay_schedule(scheduler: torch.optim.lr_scheduler.LambdaLR, cfg: TrainConfig) -> list[str]:
    """Lay a restored scheduler's schedule out again from `cfg`; return what changed ("steps 3 -> 6").

    LambdaLR.load_state_dict restores the saved WarmupCosine (its warm-up, total and floor) and
    base lr, so a resume with a larger `steps` would otherwise keep the old, finished schedule
    and train on at the floor. After this the resumed run follows the schedule a fresh run with
    `cfg` would follow, from the resumed step on (the lr may jump at that step).
    """
    changes = []
    want = {"warmup": cfg.warmup_steps, "total": max(cfg.steps, 1), "min_ratio": cfg.min_lr_ratio}
    names = {"warmup": "warmup_steps", "total": "steps", "min_ratio": "min_lr_ratio"}
    for fn in scheduler.lr_lambdas:
        for key, value in want.items():
            if getattr(fn, key) != value:
                change = f"{names[key]} {getattr(fn, key)} -> {value}"
                if change not in changes:
                    changes.append(change)
                setattr(fn, key, value)
    if any(b != cfg.lr for b in scheduler.base_lrs):
        changes.append(f"lr {scheduler.base_lrs[0]:g} -> {cfg.lr:g}")
        scheduler.base_lrs = [cfg.lr for _ in scheduler.base_lrs]
        for group in scheduler.optimizer.param_groups:
            group["initial_lr"] = cfg.lr
    if changes:
        lrs = [base * fn(scheduler.last_epoch)
               for base, fn in zip(scheduler.base_lrs, scheduler.lr_lambdas, strict=False)]
        for group, lr in zip(scheduler.optimizer.param_groups, lrs, strict=False):
            group["lr"] = lr
        scheduler._last_lr = list(lrs)
    return changes


class EMA:
    """Exponential moving average of named parameters (the trained ones: predictor, fusion, DiT ...).

    decay_t = min(decay, (1 + t) / (10 + t)) so that early averages are not dominated by the
    random initialization. Frozen weights never change and are not tracked.
    """

    def __init__(self, named_params: list[tuple[str, nn.Parameter]], decay: float) -> None:
        self.decay = decay
        self.num_updates = 0
        self.shadow = {n: p.detach().clone().float() for n, p in named_params}

    @torch.no_grad()
    def update(self, named_params: list[tuple[str, nn.Parameter]]) -> None:
        self.num_updates += 1
        d = min(self.decay, (1 + self.num_updates) / (10 + self.num_updates))
        shadow = [self.shadow[n] for n, _ in named_params]
        params = [p.detach().float() for _, p in named_params]
        if all(not hasattr(t, "device_mesh") for t in shadow):  # the same two ops, one call each
            torch._foreach_mul_(shadow, d)
            torch._foreach_add_(shadow, params, alpha=1 - d)
            return
        for s, p in zip(shadow, params, strict=True):
            s.mul_(d).add_(p, alpha=1 - d)

    @contextlib.contextmanager
    def applied(self, named_params: list[tuple[str, nn.Parameter]]):
        """Temporarily load the averaged weights into the model (for validation and saving)."""
        backup = {n: p.detach().clone() for n, p in named_params}
        with torch.no_grad():
            for n, p in named_params:
                p.copy_(self.shadow[n].to(p.dtype))
        try:
            yield
        finally:
            with torch.no_grad():
                for n, p in named_params:
                    p.copy_(backup[n])

    def state_dict(self) -> dict[str, torch.Tensor]:
        return dict(self.shadow)

    def load_state_dict(self, tensors: dict[str, torch.Tensor], num_updates: int) -> None:
        missing = sorted(set(self.shadow) - set(tensors))
        if missing:
            raise KeyError(f"EMA state lacks {len(missing)} parameters, e.g. {missing[:3]}")
        for n in self.shadow:
            self.shadow[n] = tensors[n].clone().float()
        self.num_updates = int(num_updates)
