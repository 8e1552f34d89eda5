"""A tiny stand-in model and recipe for the trainer's own properties (resume, DDP, signals).

The real stages (Omega0Policy, ActionVLM) are tested in test_stages.py; these tests check
the machinery with a model small enough to train thousands of steps in a second.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from omega0.training.trainer import Recipe


class StandInModel(nn.Module):
    def __init__(self, noise: float = 0.1, width: int = 16) -> None:
        super().__init__()
        self.noise, self.width = noise, width
        self.encoders = nn.Linear(6, 6)  # a frozen "encoder" (the trainer must leave it alone)
        self.net = nn.Sequential(nn.Linear(6, width), nn.Tanh(), nn.Linear(width, 2))

    def compute_loss(self, batch):
        x = self.encoders(batch["x"])
        if self.noise:  # draws from the global torch RNG, like the diffusion loss does
            x = x + self.noise * torch.randn_like(x)
        err = (self.net(x) - batch["y"]) ** 2
        loss = err.mean()
        e = err.detach()
        return loss, {"mse_0": float(e[:, 0].mean()), "mse_1": float(e[:, 1].mean())}

    def save_pretrained(self, d) -> None:
        d = Path(d)
        save_file({k: v.contiguous() for k, v in self.state_dict().items()}, str(d / "model.safetensors"))
        (d / "config.json").write_text(json.dumps({"noise": self.noise, "width": self.width}))

    @classmethod
    def from_pretrained(cls, d) -> StandInModel:
        d = Path(d)
        cfg = json.loads((d / "config.json").read_text())
        m = cls(**cfg)
        m.load_state_dict(load_file(str(d / "model.safetensors")))
        return m


class PairDataset(torch.utils.data.Dataset):
    def __init__(self, n: int, seed: int) -> None:
        g = torch.Generator().manual_seed(seed)
        self.x = torch.randn(n, 6, generator=g)
        w = torch.randn(6, 2, generator=torch.Generator().manual_seed(123))
        self.y = torch.tanh(self.x @ w)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i):
        return {"x": self.x[i], "y": self.y[i], "index": i}


def standin_recipe(noise: float = 0.1, n: int = 64, init_seed: int = 0) -> Recipe:
    def build():
        torch.manual_seed(init_seed)
        return StandInModel(noise=noise)

    return Recipe(
        build_model=build,
        load_model=StandInModel.from_pretrained,
        save_model=lambda m, d: m.save_pretrained(d),
        train_dataset=PairDataset(n, seed=1),
        sizes=[n],
        val_dataset=PairDataset(16, seed=2),
        frozen=("encoders.",),
    )
