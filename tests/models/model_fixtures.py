"""Helpers shared by the model tests: tiny policies, batches and observations."""

from __future__ import annotations

import torch

from omega0.data.keys import ACTION, IMAGE_EGO, IMAGE_EXO, STATE, TASK
from omega0.embodiment import get_embodiment

EMB = get_embodiment("g1_dex3")
TASKS = ["pick up the apple and place it into the basket", "wipe the table"]


def make_policy(norm_stats, preset: str = "tiny", seed: int = 0, **overrides):
    from omega0.models import Omega0Policy, get_config

    torch.manual_seed(seed)
    return Omega0Policy(get_config(preset, **overrides), norm_stats)


def raw_batch(B: int = 2, size: int = 32, horizon: int = 25, K: int = 8, seed: int = 0, views=(IMAGE_EGO,)) -> dict:
    g = torch.Generator().manual_seed(seed)
    out = {
        STATE: torch.randn(B, EMB.state_dim, generator=g),
        ACTION: torch.randn(B, horizon, EMB.action_dim, generator=g),
        "action_is_pad": torch.zeros(B, horizon, dtype=torch.bool),
        "future_is_pad": torch.zeros(B, K, dtype=torch.bool),
        TASK: [TASKS[i % len(TASKS)] for i in range(B)],
    }
    for v in views:
        out[v] = torch.randint(0, 256, (B, size, size, 3), dtype=torch.uint8, generator=g)
        out[f"future.{v}"] = torch.randint(0, 256, (B, K, size, size, 3), dtype=torch.uint8, generator=g)
    return out


def raw_observation(B: int = 1, size: int = 32, seed: int = 1) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        IMAGE_EGO: torch.randint(0, 256, (B, size, size, 3), dtype=torch.uint8, generator=g),
        IMAGE_EXO: torch.randint(0, 256, (B, size, size, 3), dtype=torch.uint8, generator=g),
        STATE: torch.randn(B, EMB.state_dim, generator=g),
        TASK: [TASKS[i % len(TASKS)] for i in range(B)],
    }


GOLDEN_FILE = "tiny_policy.safetensors"


def golden_case() -> dict[str, torch.Tensor]:
    """The seeded numbers pinned by tests/models/golden/: tiny-preset loss terms and a sampled chunk.

    Trained weights are moved off their zero init (seeded) so that the sample depends on every
    part of the network.
    """
    import numpy as np

    from omega0.data.normalize import NormStats

    rng = np.random.default_rng(0)
    state = rng.normal(size=(200, EMB.state_dim)).astype(np.float32)
    action = rng.normal(size=(200, EMB.action_dim)).astype(np.float32)
    action[:, 64:] = rng.uniform(0, 1, size=(200, 2))
    ns = NormStats.from_arrays(state, action, "g1_dex3")
    policy = make_policy(ns, seed=0)
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in policy.parameters():
            if p.requires_grad:
                p.add_(torch.randn(p.shape, generator=g) * 0.05)
    batch = raw_batch(B=2, seed=3)
    batch["rtc_prefix_len"] = torch.tensor([0, 4])
    torch.manual_seed(11)
    loss, metrics = policy.compute_loss(batch)
    noise = torch.randn(2, 25, EMB.action_dim, generator=torch.Generator().manual_seed(5))
    prefix = batch[ACTION][:, :3]
    obs = raw_observation(B=2, seed=4)
    obs[STATE] = ns.normalize_state(obs[STATE])  # sample_actions takes the normalized state
    actions = policy.sample_actions(obs, prefix=prefix, noise=noise)
    return {
        "loss": loss.detach().reshape(1),
        "loss_rtc": torch.tensor([metrics["loss_rtc"]]),
        "loss_video": torch.tensor([metrics["loss_video"]]),
        "actions": actions,
    }
