"""Self-supervised pretraining of the `sim` preset's image encoder on a benchmark's own images.

The paper's V-JEPA encoder is frozen because it is *pretrained*. No pretrained weights can
be downloaded here, and a random-init encoder gives the policy little to work with, so the
embedded benchmark pretrains its (small) V-JEPA 2 encoder on the demonstrations' images
and then freezes it, exactly as the paper freezes its encoder: caches stay valid and the
policy's recipe is unchanged.

Objective (masked image modelling, in the spirit of V-JEPA's mask-and-predict): random
patches of the input are blanked, the encoder sees the whole corrupted image, and a linear
head predicts the blanked patches' pixels (per-patch normalized, as MAE/SimMIM do).
SIMPLIFICATION: V-JEPA predicts the masked patches' *features* of an EMA target encoder;
that needs far more training than a 2-core CPU allows before it stops collapsing, so the
targets here are pixels. The encoder is the same `VJEPA2Model` class the `full` preset
loads; the result is written with `save_pretrained` and applied with `vision_init=DIR`
(training and `omega0 cache build`), so the policy checkpoint carries the weights.

Localization (with `--labels`, frames from `omega0 sim object-labels`): the simulator knows where
every task object is, so beside the masked-patch loss a linear head per (task, view) reads each
object's position in the robot's heading frame from the encoder's flattened tokens of the
*unmasked* frame (targets standardized per task and view; `label_weight` weighs the term). A
linear read-out of the flattened tokens is what `experiments/vision_probe.py` measures, and the
policy's predictor attends to those same tokens. SIMPLIFICATION: this privileged supervision
stands in for what V-JEPA 2's pretraining at scale gives a real encoder; the labels are never a
policy input. The held-out seeds' R² of each head (per object, x, y, z pooled; averaged) is written to vision_ssl.json.

    omega0 train vision --dataset DATA [--dataset ...] [--labels FRAMES.npz ...] --out DIR [--steps 3000]
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from omega0.data import OmegaDataset
from omega0.data.keys import IMAGE_EGO
from omega0.data.object_labels import load_labels
from omega0.fileio import replace_dir
from omega0.models import get_config
from omega0.models.backbone_utils import require_files
from omega0.models.image_encoders import VJEPAImageEncoder
from omega0.training.optim import WarmupCosine

log = logging.getLogger(__name__)

RECORD = "vision_ssl.json"


@dataclass(frozen=True)
class VisionSSLConfig:
    model: str = "sim"  # the omega0.models preset whose V-JEPA encoder is pretrained
    views: tuple[str, ...] = (IMAGE_EGO,)
    frame_stride: int = 2  # every n-th frame of every episode
    steps: int = 3000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 0.05
    mask_ratio: float = 0.5
    seed: int = 0
    label_weight: float = 1.0  # weight of the object-position loss when labelled frames are given
    label_val_share: float = 0.15  # the last share of each labels file's seeds is held out for R²

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1 or self.frame_stride < 1:
            raise ValueError("steps, batch_size and frame_stride must be >= 1")
        if not 0 < self.mask_ratio < 1:
            raise ValueError(f"mask_ratio must be in (0, 1), got {self.mask_ratio}")
        if self.label_weight < 0 or not 0 <= self.label_val_share < 1:
            raise ValueError("label_weight must be >= 0 and label_val_share in [0, 1)")


def load_images(roots: list[str], views: tuple[str, ...], stride: int) -> np.ndarray:
    """Every `stride`-th frame of every episode's views, (N, H, W, 3) uint8."""

    out = []
    for root in roots:
        ds = OmegaDataset(root, views=views, load_future=False)
        for e in tqdm(range(ds.meta.num_episodes), desc=f"images {Path(root).name}"):
            ep = ds.read_episode(e, keys=list(views))
            out += [np.asarray(ep[v])[::stride] for v in views]
    if not out:
        raise ValueError(f"no images in {roots}")
    return np.concatenate(out)


def patchify(x: torch.Tensor, p: int) -> torch.Tensor:
    """(B, 3, H, W) -> (B, N, 3*p*p), row-major patches (the encoder's token order)."""
    B, C, H, W = x.shape
    x = x.view(B, C, H // p, p, W // p, p)  # (B, C, gh, p, gw, p)
    return x.permute(0, 2, 4, 1, 3, 5).reshape(B, (H // p) * (W // p), C * p * p)


def masked_pixel_loss(encoder, head: nn.Module, images: torch.Tensor, mask_ratio: float,
                      generator: torch.Generator) -> torch.Tensor:
    """Blank a random `mask_ratio` of patches, predict their per-patch-normalized pixels."""
    x = encoder.pixels(images)[:, 0]  # (B, 3, crop, crop), normalized
    p = encoder.patch
    target = patchify(x, p)  # (B, N, 3pp)
    target = (target - target.mean(-1, keepdim=True)) / (target.var(-1, keepdim=True) + 1e-6).sqrt()
    B, N = target.shape[:2]
    masked = torch.rand(B, N, generator=generator) < mask_ratio  # (B, N)
    g = encoder.grid
    pix_mask = masked.view(B, 1, g[0], 1, g[1], 1).expand(-1, 3, -1, p, -1, p).reshape_as(x)
    tokens = encoder.backbone(pixel_values_videos=torch.where(pix_mask, 0.0, x).unsqueeze(1)).last_hidden_state
    err = ((head(tokens) - target) ** 2).mean(-1)  # (B, N)
    return (err * masked).sum() / masked.sum().clamp(min=1)


class LocalizationTask:
    """One (labels file, view): its frames split by seed, standardized targets and a linear head."""

    def __init__(self, path: str, view: str, frames, val_share: float, num_tokens: int, dim: int) -> None:
        self.name = f"{frames.task}/{view.rsplit('.', 1)[-1]}"
        self.path, self.bodies = path, frames.bodies
        seeds = np.unique(frames.seeds)
        n_val = int(round(val_share * len(seeds)))
        val_seeds = seeds[len(seeds) - n_val:] if n_val else seeds[:0]
        is_val = np.isin(frames.seeds, val_seeds)
        y = frames.positions.reshape(len(frames.positions), -1)  # (N, 3 * objects)
        self.images, self.targets = frames.images[view][~is_val], y[~is_val]
        self.val_images, self.val_targets = frames.images[view][is_val], y[is_val]
        if len(self.images) == 0:
            raise ValueError(f"{path}: no training frames left for view {view} after holding out {n_val} seeds")
        self.mean, self.std = self.targets.mean(0), self.targets.std(0) + 1e-3
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(num_tokens * dim, y.shape[1]))

    def loss(self, tokens: torch.Tensor, idx: np.ndarray) -> torch.Tensor:
        """MSE of the head on `tokens` (B, N, D) of frames `idx`, in standardized target units."""
        target = torch.from_numpy((self.targets[idx] - self.mean) / self.std).float()
        return ((self.head(tokens) - target) ** 2).mean()


    @torch.no_grad()
    def held_out_r2(self, encoder) -> float | None:
        """Mean R² over the held-out seeds' targets (None without held-out frames)."""
        if len(self.val_images) < 2:
            return None
        preds = []
        for i in range(0, len(self.val_images), 128):
            tok = encoder.backbone(pixel_values_videos=encoder.pixels(torch.from_numpy(self.val_images[i:i + 128])))
            preds.append(self.head(tok.last_hidden_state).numpy() * self.std + self.mean)
        pred, y = np.concatenate(preds), self.val_targets
        # per object, x, y, z pooled (a coordinate that barely moves neither dominates nor vanishes)
        sse = ((pred - y) ** 2).sum(0).reshape(-1, 3).sum(1)
        sst = ((y - y.mean(0)) ** 2).sum(0).reshape(-1, 3).sum(1)
        keep = sst > 1e-8  # an object that never moves on these seeds has no R²
        return float(np.mean(1.0 - sse[keep] / sst[keep]))


def localization_loss(encoder, tasks: list[LocalizationTask], step: int, batch_size: int,
                      generator: torch.Generator, per_step: int = 4) -> tuple[torch.Tensor, dict[str, float]]:
    """`per_step` (task, view) heads in turn, batch_size // per_step frames each, one encoder pass."""
    k = min(per_step, len(tasks))
    chosen = [tasks[(step * k + i) % len(tasks)] for i in range(k)]
    n = max(1, batch_size // k)
    idx = [torch.randint(0, len(t.images), (n,), generator=generator).numpy() for t in chosen]
    images = torch.from_numpy(np.concatenate([t.images[i] for t, i in zip(chosen, idx, strict=True)]))
    tokens = encoder.backbone(pixel_values_videos=encoder.pixels(images)).last_hidden_state  # (k*n, N, D)
    losses = [t.loss(tokens[j * n:(j + 1) * n], i) for j, (t, i) in enumerate(zip(chosen, idx, strict=True))]
    return torch.stack(losses).mean(), {t.name: float(v.detach()) for t, v in zip(chosen, losses, strict=True)}


def pretrain_vision(roots: list[str], out: str | Path, cfg: VisionSSLConfig, progress: bool = True,
                    labels: list[str] = ()) -> Path:
    """Train the preset's V-JEPA encoder on the datasets' images (and labelled frames); write it atomically."""
    out = Path(out)
    torch.manual_seed(cfg.seed)
    enc_cfg = get_config(cfg.model).encoders.vjepa
    if enc_cfg.path is not None:
        raise ValueError(f"model preset {cfg.model!r} loads a pretrained V-JEPA from {enc_cfg.path}; nothing to "
                         "pretrain")
    if not roots and not labels:
        raise ValueError("train vision: give --dataset or --labels")
    encoder = VJEPAImageEncoder.build(enc_cfg)
    tasks = _localization_tasks(labels, cfg, encoder)
    pools = ([load_images(roots, cfg.views, cfg.frame_stride)] if roots else []) + [t.images for t in tasks]
    images = np.concatenate(pools)  # every image also feeds the masked-patch loss
    t0 = time.perf_counter()
    losses, loc_losses = _train(encoder, tasks, images, cfg, progress)
    localization = {t.name: {"labels": t.path, "bodies": t.bodies, "frames": int(len(t.images)),
                             "held_out_frames": int(len(t.val_images)),
                             "loss_last_100": float(np.mean(loc_losses.get(t.name, [np.nan])[-100:])),
                             "held_out_r2": t.held_out_r2(encoder)} for t in tasks}
    record = {"config": asdict(cfg), "datasets": [str(r) for r in roots], "images": int(len(images)),
              "loss_first_100": float(np.mean(losses[:100])), "loss_last_100": float(np.mean(losses[-100:])),
              "seconds": round(time.perf_counter() - t0, 1), "localization": localization}
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    tmp.mkdir(parents=True, exist_ok=True)
    encoder.backbone_model.save_pretrained(str(tmp), safe_serialization=True)
    (tmp / RECORD).write_text(json.dumps(record, indent=2))
    # a complete encoder is in place at every moment but the renames
    replace_dir(tmp, out, out.parent / f".{out.name}.old-{os.getpid()}")
    log.info("wrote %s (masked-pixel loss %.4f -> %.4f)", out, record["loss_first_100"], record["loss_last_100"])
    return out


def _localization_tasks(labels, cfg: VisionSSLConfig, encoder) -> list[LocalizationTask]:
    """One localization head per labelled-frames file and view."""
    num_tokens = encoder.grid[0] * encoder.grid[1]
    tasks: list[LocalizationTask] = []
    for path in labels:
        frames = load_labels(path)
        missing = [v for v in cfg.views if v not in frames.images]
        if missing:
            raise ValueError(f"{path}: holds no frames of view(s) {missing}")
        tasks += [LocalizationTask(str(path), v, frames, cfg.label_val_share, num_tokens, encoder.dim)
                  for v in cfg.views]
    return tasks


def _train(encoder, tasks: list[LocalizationTask], images: np.ndarray, cfg: VisionSSLConfig,
           progress: bool) -> tuple[list[float], dict[str, list[float]]]:
    """The masked-pixel (and localization) training loop; (losses, localization losses by task)."""
    for prm in encoder.backbone.parameters():
        prm.requires_grad_(True)
    encoder.backbone.train()
    head = nn.Linear(encoder.dim, 3 * encoder.patch**2)
    params = list(encoder.backbone.parameters()) + list(head.parameters())
    params += [p for t in tasks for p in t.head.parameters()]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, WarmupCosine(max(1, cfg.steps // 20), cfg.steps, 0.05))
    gen = torch.Generator().manual_seed(cfg.seed)
    losses: list[float] = []
    loc_losses: dict[str, list[float]] = {}
    bar = tqdm(range(cfg.steps), desc="vision ssl", disable=not progress)
    for _ in bar:
        idx = torch.randint(0, len(images), (cfg.batch_size,), generator=gen)
        batch = torch.from_numpy(images[idx.numpy()])
        flip = torch.rand(cfg.batch_size, generator=gen) < 0.5  # mirrored layouts exist (either hand)
        batch = torch.where(flip[:, None, None, None], batch.flip(2), batch)
        loss = masked_pixel_loss(encoder, head, batch, cfg.mask_ratio, gen)
        if tasks and cfg.label_weight > 0:
            loc, parts = localization_loss(encoder, tasks, len(losses), cfg.batch_size, gen)
            for name, v in parts.items():
                loc_losses.setdefault(name, []).append(v)
            loss = loss + cfg.label_weight * loc
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if len(losses) % 50 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-50:]):.4f}")
    encoder.backbone.eval()
    return losses, loc_losses


def load_vision_init(encoder, directory: str | Path) -> None:
    """Copy a `pretrain_vision` encoder's weights into a (random-init) VJEPAImageEncoder, in place."""
    from transformers import VJEPA2Model  # lazy: transformers is slow to import

    root = require_files(directory, "vision_init (an `omega0 train vision` output)", ("config.json",),
                         ("model.safetensors",))
    src = VJEPA2Model.from_pretrained(str(root), local_files_only=True).encoder
    want = {k: tuple(v.shape) for k, v in encoder.backbone.state_dict().items()}
    have = {k: tuple(v.shape) for k, v in src.state_dict().items()}
    if want != have:
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))[:4]
        raise ValueError(f"{root}: its encoder does not fit this policy's V-JEPA config (differs at {diff})")
    with torch.no_grad():
        encoder.backbone.load_state_dict(src.state_dict())
