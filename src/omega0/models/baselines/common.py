"""What the baselines share: a ResNet-18-style image encoder trained from scratch, image and
state inputs, norm-stat checks, and one checkpoint format.

Images. The baselines see raw camera frames (uint8 (B, H, W, 3), the dataset's and the
simulator's own), resized to ``image_size``, scaled to [0, 1] and standardized with the
ImageNet mean/std. They do not reuse ω-0's cached V-JEPA features: the paper's ACT and
Diffusion Policy carry their own ResNet-18 image encoders, and feeding them ω-0's encoder
would make the comparison one of action heads only. SIMPLIFICATION: the encoder is trained
from scratch with the policy (no ImageNet weights can be downloaded here), with GroupNorm in
place of BatchNorm (as Diffusion Policy does; BatchNorm's running statistics and an EMA of
the weights do not mix).

Checkpoint (the same directory layout as Omega0Policy's, so `Omega0Policy.from_pretrained`
and every command that loads a policy dispatch here by config.json's "format"):

    model.safetensors   every parameter and buffer
    config.json         {"format": "omega0-baseline", "version": 1, "policy": "act" | "dp",
                         "config": {...}, "norm_stats_fingerprint": "..."}
    norm_stats.json     the training data's NormStats (loading refuses a missing or changed one)
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Self

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn

from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, STATE, TASK, VIEW_KEYS
from omega0.data.normalize import NormStats
from omega0.embodiment import EMBODIMENTS, check_norm_stats, get_embodiment
from omega0.fileio import atomic_write, atomic_write_json
from omega0.models.checkpoint_dir import CONFIG, NORM_STATS, WEIGHTS, CheckpointError, read_checkpoint_config
from omega0.models.config import split_dotted
from omega0.overrides import from_dict

FORMAT = "omega0-baseline"
FORMAT_VERSION = 1
RGB_VIEWS = tuple(k for k in VIEW_KEYS if k != DEPTH_EXO)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
BASELINES: dict[str, type[BaselinePolicy]] = {}  # kind -> class, filled as each subclass is defined


# ------------------------------------------------------------------------------ configs
@dataclass(frozen=True)
class ResNetConfig:
    """A ResNet-18-style backbone: stem (7x7/2 conv, 3x3/2 max-pool), then len(widths) stages
    of `blocks` basic blocks (the first at stride 1, the others at stride 2).
    ResNet-18 itself is widths (64, 128, 256, 512), blocks (2, 2, 2, 2)."""

    widths: tuple[int, ...] = (64, 128, 256, 512)
    blocks: tuple[int, ...] = (2, 2, 2, 2)
    group_size: int = 16  # GroupNorm groups = channels // group_size (at least 1)

    def __post_init__(self) -> None:
        if not self.widths or len(self.widths) != len(self.blocks):
            raise ValueError(f"ResNetConfig: widths {self.widths} and blocks {self.blocks} need the same, "
                             "non-zero length")
        if min(self.widths) < 1 or min(self.blocks) < 1 or self.group_size < 1:
            raise ValueError(f"ResNetConfig: widths, blocks and group_size must be >= 1, got {self}")

    def grid(self, image_size: int) -> int:
        """Side of the output feature map for a square input of `image_size` pixels."""
        s = _down(_down(image_size, 7, 2, 3), 3, 2, 1)  # stem conv, max-pool
        for _ in self.widths[1:]:
            s = _down(s, 3, 2, 1)
        return s


def _down(n: int, k: int, s: int, p: int) -> int:
    return (n + 2 * p - k) // s + 1


def config_from_dict(tp, data: dict, where: str):
    """A frozen config dataclass from its to_dict() form (nested dataclasses and tuples)."""
    return from_dict(tp, data, where)


def replace_config(cfg, overrides: Mapping[str, object]):
    """dataclasses.replace with dotted keys for nested configs ("backbone.widths": (8, 16))."""
    flat, nested = split_dotted(overrides)
    names = {f.name for f in dataclasses.fields(cfg)}
    for head, kw in nested.items():
        if head not in names or not dataclasses.is_dataclass(getattr(cfg, head)):
            raise ValueError(f"{type(cfg).__name__} has no nested config {head!r}")
        flat[head] = replace_config(getattr(cfg, head), kw)
    unknown = sorted(set(flat) - names)
    if unknown:
        raise ValueError(f"unknown {type(cfg).__name__} fields {unknown}; known: {sorted(names)}")
    return dataclasses.replace(cfg, **flat)


class BaselineConfig:
    """``to_dict`` and ``replace`` (dotted overrides, validated) for the baselines' frozen config dataclasses."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **overrides) -> Self:
        return replace_config(self, overrides)


@dataclass(frozen=True)
class BaselineIOConfig(BaselineConfig):
    """The fields every baseline config starts with: what it reads and what it predicts (check_io_fields)."""

    name: str = "custom"
    embodiment: str = "g1_dex3"
    horizon: int = 25  # chunk length H (ω-0's)
    view: str = IMAGE_EGO
    image_size: int = 96


def check_io_fields(cfg) -> list[str]:
    """Errors in the fields every baseline config has (embodiment, horizon, view, image_size)."""
    errors = []
    if cfg.embodiment not in EMBODIMENTS:
        errors.append(f"unknown embodiment {cfg.embodiment!r}; known: {sorted(EMBODIMENTS)}")
    if cfg.horizon < 2:
        errors.append(f"horizon must be >= 2, got {cfg.horizon}")
    if cfg.view not in RGB_VIEWS:
        errors.append(f"view must be a camera view, one of {list(RGB_VIEWS)}, got {cfg.view!r}")
    if cfg.image_size < 16:
        errors.append(f"image_size must be >= 16 pixels, got {cfg.image_size}")
    return errors


# ------------------------------------------------------------------------------ image encoder
def _groups(c: int, group_size: int) -> int:
    g = max(1, c // group_size)
    while c % g:
        g -= 1
    return g


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, group_size: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.norm1 = nn.GroupNorm(_groups(cout, group_size), cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.norm2 = nn.GroupNorm(_groups(cout, group_size), cout)
        self.skip = None
        if stride != 1 or cin != cout:
            self.skip = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False),
                                      nn.GroupNorm(_groups(cout, group_size), cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.relu(self.norm1(self.conv1(x)))
        h = self.norm2(self.conv2(h))
        return F.relu(h + (x if self.skip is None else self.skip(x)))


class ResNetBackbone(nn.Module):
    """(B, 3, S, S) standardized images -> (B, widths[-1], g, g) feature maps."""

    def __init__(self, config: ResNetConfig) -> None:
        super().__init__()
        w0, gs = config.widths[0], config.group_size
        self.stem = nn.Sequential(nn.Conv2d(3, w0, 7, 2, 3, bias=False), nn.GroupNorm(_groups(w0, gs), w0),
                                  nn.ReLU(), nn.MaxPool2d(3, 2, 1))
        stages, cin = [], w0
        for i, (w, n) in enumerate(zip(config.widths, config.blocks, strict=True)):
            blocks = [BasicBlock(cin, w, 1 if i == 0 else 2, gs)] + [BasicBlock(w, w, 1, gs) for _ in range(n - 1)]
            stages.append(nn.Sequential(*blocks))
            cin = w
        self.stages = nn.Sequential(*stages)
        self.out_channels = cin

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))


def prepare_images(x, size: int, *, crop: int | None = None, train: bool = False,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """uint8 (B, H, W, 3) camera frames -> standardized float (B, 3, S, S).

    Resized to `size` (bilinear, antialiased) when they are another size; with `crop`, a
    crop x crop window (random per example in training, centred otherwise) is taken after.
    """
    x = torch.as_tensor(x)
    if x.dim() != 4 or x.shape[-1] != 3:
        raise ValueError(f"images must be (B, H, W, 3) RGB frames, got shape {tuple(x.shape)}")
    if x.dtype != torch.uint8:
        raise ValueError(f"images must be uint8 (0..255), got {x.dtype}")
    x = x.permute(0, 3, 1, 2).float().div_(255.0)  # (B, 3, H, W)
    if tuple(x.shape[-2:]) != (size, size):
        x = F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    if crop is not None and crop < size:
        B = x.shape[0]
        if train:
            off = torch.randint(0, size - crop + 1, (B, 2), generator=generator)
        else:
            off = torch.full((B, 2), (size - crop) // 2, dtype=torch.long)
        x = torch.stack([x[b, :, i:i + crop, j:j + crop] for b, (i, j) in enumerate(off.tolist())])
    mean = torch.tensor(IMAGENET_MEAN, dtype=x.dtype).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, dtype=x.dtype).view(1, 3, 1, 1)
    return (x - mean) / std


# ------------------------------------------------------------------------------ the policy base
class BaselinePolicy(nn.Module):
    """The Omega0Policy interface for the baselines: compute_loss, sample_actions, reset,
    save_pretrained / from_pretrained, norm_stats. Subclasses set `kind` and `config_class`."""

    kind: ClassVar[str] = ""
    config_class: ClassVar[type] = object

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        if cls.kind:
            BASELINES[cls.kind] = cls  # a subclass registers itself: from_pretrained finds it by config.json's "policy"

    def __init__(self, config, norm_stats) -> None:
        super().__init__()
        if not isinstance(config, self.config_class):
            raise TypeError(f"{type(self).__name__} needs a {self.config_class.__name__}, got {type(config).__name__}")
        self.config = config
        self.embodiment = get_embodiment(config.embodiment)
        check_norm_stats(norm_stats, self.embodiment, type(self).__name__)
        self.norm_stats = norm_stats

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    @property
    def horizon(self) -> int:
        return self.config.horizon

    # ------------------------------------------------------------------ inputs
    def _images(self, batch: Mapping) -> torch.Tensor:
        key = self.config.view
        if key not in batch:
            raise KeyError(f"{type(self).__name__} reads the {key!r} camera; the batch has {sorted(batch)}")
        x = torch.as_tensor(batch[key])
        if x.dim() == 3:
            x = x[None]
        return x

    def _state(self, batch: Mapping) -> torch.Tensor:
        """(B, S) the batch's state, NORMALIZED (as the dataset and the runtime's executor give it)."""
        if STATE not in batch:
            raise KeyError(f"batch has no {STATE!r}")
        s = torch.as_tensor(batch[STATE])
        if s.dim() == 1:
            s = s[None]
        if s.dim() != 2 or s.shape[-1] != self.embodiment.state_dim:
            raise ValueError(f"{STATE!r} has shape {tuple(s.shape)}; expected (B, {self.embodiment.state_dim})")
        return s.to(self.device).float()

    def _targets(self, batch: Mapping) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized action chunk (B, H, A) and its weight (B, H): 0 on padded frames."""
        a = torch.as_tensor(batch[ACTION]).to(self.device).float()
        H, A = self.config.horizon, self.embodiment.action_dim
        if a.dim() != 3 or a.shape[1:] != (H, A):
            raise ValueError(f"batch {ACTION!r} has shape {tuple(a.shape)}; expected (B, {H}, {A})")
        w = torch.ones(a.shape[:2], device=a.device)
        if "action_is_pad" in batch:
            w = w * (~torch.as_tensor(batch["action_is_pad"]).to(a.device).bool()).float()
        return a, w

    def _check_noise(self, noise, B: int) -> torch.Tensor | None:
        if noise is None:
            return None
        n = torch.as_tensor(noise).to(self.device).float()
        if n.dim() == 2:
            n = n[None]
        want = (B, self.config.horizon, self.embodiment.action_dim)
        if tuple(n.shape) != want:
            raise ValueError(f"noise has shape {tuple(n.shape)}; expected {want}")
        return n

    def _check_prefix(self, prefix, B: int) -> torch.Tensor | None:
        if prefix is None:
            return None
        p = torch.as_tensor(prefix).to(self.device).float()
        if p.dim() == 2:
            p = p[None]
        if p.dim() != 3 or p.shape[0] != B or p.shape[2] != self.embodiment.action_dim or p.shape[1] > self.horizon:
            raise ValueError(f"prefix has shape {tuple(p.shape)}; expected ({B}, M <= {self.horizon}, "
                             f"{self.embodiment.action_dim})")
        return p if p.shape[1] else None

    def image_keys(self, task: str) -> tuple[str, ...]:
        """The camera views an observation must carry: the one configured (`model.view`), for every task."""
        return (self.config.view,)

    def reset(self) -> None:
        """Start of an episode (subclasses with per-episode state clear it)."""

    # ------------------------------------------------------------------ save / load
    def save_pretrained(self, directory: str | os.PathLike) -> Path:
        """Write model.safetensors, config.json and norm_stats.json atomically into `directory`."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "version": FORMAT_VERSION, "policy": self.kind,
                "config": dataclasses.asdict(self.config), "norm_stats_fingerprint": self.norm_stats.fingerprint()}
        tensors = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        atomic_write(d / WEIGHTS, lambda p: save_file(tensors, str(p),
                                                      metadata={"format": FORMAT, "policy": self.kind}))
        self.norm_stats.save(d / NORM_STATS)  # atomic itself
        atomic_write_json(d / CONFIG, meta, indent=2, sort_keys=True)
        return d

    @classmethod
    def upgrade_config(cls, config: dict) -> dict:
        """A saved config.json "config" as this version reads it (fields whose default changed)."""
        return config

    @classmethod
    def from_pretrained(cls, directory: str | os.PathLike, *, map_location: str | torch.device = "cpu"):
        """Load a baseline checkpoint; on BaselinePolicy itself, the class named in config.json."""
        d = Path(directory)
        meta = read_checkpoint_config(d, "baseline")
        if meta.get("format") != FORMAT or meta.get("version") != FORMAT_VERSION:
            raise CheckpointError(f"{d / CONFIG}: not an {FORMAT} v{FORMAT_VERSION} config "
                                  f"(format={meta.get('format')!r}, version={meta.get('version')!r})")
        kind = meta.get("policy")
        if kind not in BASELINES:
            raise CheckpointError(f"{d / CONFIG}: unknown baseline {kind!r}; known: {sorted(BASELINES)}")
        target = BASELINES[kind]
        if cls is not BaselinePolicy and target is not cls:
            raise CheckpointError(f"{d}: holds a {kind!r} policy, not a {cls.kind!r} one")
        try:
            config = config_from_dict(target.config_class, target.upgrade_config(meta["config"]),
                                      target.config_class.__name__)
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{d / CONFIG}: bad {kind} config: {exc}") from exc
        try:
            norm = NormStats.load(d / NORM_STATS)
        except ValueError as exc:
            raise CheckpointError(f"{d / NORM_STATS}: {exc}") from exc
        if norm.fingerprint() != meta.get("norm_stats_fingerprint"):
            raise CheckpointError(f"{d / NORM_STATS}: norm stats fingerprint {norm.fingerprint()} does not match "
                                  f"the one the policy was saved with ({meta.get('norm_stats_fingerprint')})")
        try:
            policy = target(config, norm)
        except ValueError as exc:
            raise CheckpointError(f"{d}: {exc}") from exc
        tensors = load_file(str(d / WEIGHTS), device="cpu")
        expected = policy.state_dict()
        missing, unexpected = sorted(set(expected) - set(tensors)), sorted(set(tensors) - set(expected))
        if missing or unexpected:
            raise CheckpointError(f"{d / WEIGHTS}: weights do not match the config: missing {missing[:5]}, "
                                  f"unexpected {unexpected[:5]}")
        for k, v in expected.items():
            if tuple(v.shape) != tuple(tensors[k].shape):
                raise CheckpointError(f"{d / WEIGHTS}: {k} has shape {tuple(tensors[k].shape)}, "
                                      f"the config builds {tuple(v.shape)}")
        policy.load_state_dict(tensors, strict=True)
        return policy.to(map_location)


def batch_size(obs: Mapping, view: str) -> int:
    for k in (STATE, view, ACTION):
        if k in obs:
            x = torch.as_tensor(obs[k])
            return 1 if (k == STATE and x.dim() == 1) or (k == view and x.dim() == 3) else int(x.shape[0])
    if TASK in obs and not isinstance(obs[TASK], str):
        return len(obs[TASK])
    raise KeyError("cannot infer the batch size: the observation has no state, image or action")


def sinusoidal(t: torch.Tensor, dim: int) -> torch.Tensor:
    """(B,) positions or timesteps -> (B, dim) sin/cos features (Transformer / DDPM style)."""
    half = dim // 2
    freq = torch.exp(-np.log(10_000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / max(half - 1, 1))
    arg = t.float()[:, None] * freq[None]  # (B, half)
    return torch.cat([arg.sin(), arg.cos()], dim=-1)


__all__ = [
    "BaselineConfig", "BaselineIOConfig", "BaselinePolicy", "ResNetBackbone", "ResNetConfig", "prepare_images",
    "replace_config", "config_from_dict", "FORMAT"]
