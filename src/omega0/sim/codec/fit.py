"""The motion codec's training loop: normalization, the fit itself, its held-out reconstruction error, and
the ways to start from an existing codec (frozen encoder, a new decoder)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from omega0.sim.codec.motion import J
from omega0.sim.controller import MotionCodec, MotionCodecConfig


def fit_normalization(codec: MotionCodec, ref: np.ndarray, proprio: np.ndarray) -> None:
    """Statistics of the encoded reference (per window position; relative to the codec's anchor) and proprio."""
    cur = codec.anchor(torch.as_tensor(proprio)).numpy()[:, None]  # (N, 1, 33)
    rel = ref - cur
    codec.set_normalization(rel.mean(0), rel.std(0), proprio.mean(0), proprio.std(0))


@dataclass(frozen=True)
class FitConfig:
    """Training of the motion codec."""

    steps: int = 4000
    batch_size: int = 512
    lr: float = 2e-3
    weight_decay: float = 1e-5
    seed: int = 0
    num_motions: int = 400
    motion_length: int = 240
    holdout_fraction: float = 0.1

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 1 or self.lr <= 0:
            raise ValueError(f"steps, batch_size and lr must be positive: {self}")
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ValueError(f"holdout_fraction must be in (0, 1), got {self.holdout_fraction}")


def consecutive_samples(ref: np.ndarray, tol: float = 0.05) -> np.ndarray:
    """(N-1,) bool: sample i+1 is the frame after sample i of the same motion.

    Samples are stored motion after motion, frame after frame; at a boundary the next
    sample's window does not continue this one (its first joint frame is not this window's
    second, within `tol` rad: the experts replan a little from frame to frame).
    """
    if len(ref) < 2:
        return np.zeros(0, dtype=bool)
    step = np.abs(ref[1:, 0, :J] - ref[:-1, 1, :J]).max(-1)
    return step < tol


def reconstruction_error(codec: MotionCodec, ref: np.ndarray, proprio: np.ndarray) -> dict[str, float]:
    """Decoded next target vs the reference's first frame on held-out samples."""
    with torch.no_grad():
        r, p = torch.as_tensor(ref), torch.as_tensor(proprio)
        out = torch.cat([codec.decode(codec.encode(r[i : i + 4096], p[i : i + 4096]), p[i : i + 4096])
                         for i in range(0, len(r), 4096)])
        err = (out - r[:, 0]).abs()  # (N, 33)
    return {
        "joint_mae_rad": float(err[:, :J].mean()),
        "joint_p99_rad": float(err[:, :J].flatten().quantile(0.99)) if err.numel() < 2**24 else float("nan"),
        "base_velocity_mae_mps": float(err[:, J : J + 2].mean()),
        "yaw_rate_mae_radps": float(err[:, J + 2].mean()),
        "height_mae_m": float(err[:, J + 3].mean()),
        "num_samples": int(len(r)),
    }


def fit_codec(
    ref: np.ndarray,
    proprio: np.ndarray,
    config: MotionCodecConfig | None = None,
    fit: FitConfig | None = None,
    progress: bool = True,
    init: MotionCodec | None = None,
) -> tuple[MotionCodec, dict]:
    """Train a codec on (reference window, proprio) samples; returns it and a report with held-out errors.

    With `init`, fine-tune that codec (its normalization is kept) instead of starting afresh.
    """
    fit = fit or FitConfig()
    torch.manual_seed(fit.seed)
    rng = np.random.default_rng(fit.seed)
    n = len(ref)
    perm = rng.permutation(n)
    n_hold = max(1, int(n * fit.holdout_fraction))
    hold, train = perm[:n_hold], perm[n_hold:]
    if init is None:
        codec = MotionCodec(config)
        fit_normalization(codec, ref[train], proprio[train])
    else:
        codec = init
    r_t, p_t = torch.as_tensor(ref), torch.as_tensor(proprio)
    train_mask = np.zeros(n, dtype=bool)
    train_mask[train] = True
    temporal = codec.config.temporal_weight > 0
    # With the temporal term, draw samples whose next frame is also a training sample.
    pool = np.flatnonzero(train_mask[:-1] & train_mask[1:] & consecutive_samples(ref)) if temporal else train
    if len(pool) == 0:
        raise ValueError("fit_codec: temporal_weight > 0 but no two consecutive samples of one motion were found")
    pool_t = torch.as_tensor(pool)
    t0 = time.time()
    metrics = _train_loop(codec, r_t, p_t, pool_t, temporal, fit, progress)
    codec.eval()
    report = {
        "train_samples": int(len(train)),
        "holdout_samples": int(n_hold),
        "steps": fit.steps,
        "final_train_metrics": metrics,
        "train_seconds": round(time.time() - t0, 1),
        "reconstruction_holdout": reconstruction_error(codec, ref[hold], proprio[hold]),
    }
    codec.training_report = report
    return codec, report


def _train_loop(codec: MotionCodec, r_t: torch.Tensor, p_t: torch.Tensor, pool_t: torch.Tensor, temporal: bool,
                fit: FitConfig, progress: bool) -> dict:
    """AdamW with a one-cycle schedule on batches drawn from `pool_t`; the last step's metrics."""
    trainable = [p for p in codec.parameters() if p.requires_grad]  # the decoder alone after freeze_latent
    opt = torch.optim.AdamW(trainable, lr=fit.lr, weight_decay=fit.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=fit.lr, total_steps=fit.steps, pct_start=0.05)
    codec.train()
    bar = tqdm(range(fit.steps), desc="fit-controller", disable=not progress)
    metrics = {}
    for step in bar:
        idx = pool_t[torch.randint(0, len(pool_t), (fit.batch_size,))]
        nxt = (r_t[idx + 1], p_t[idx + 1]) if temporal else (None, None)
        loss, metrics = codec.compute_loss(r_t[idx], p_t[idx], *nxt)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, 1.0)
        opt.step()
        sched.step()
        if step % 50 == 0:
            bar.set_postfix(next_mse=f"{metrics['next_mse']:.4f}", win=f"{metrics['window_mse']:.3f}")
    return metrics


def freeze_latent(codec: MotionCodec) -> MotionCodec:
    """Freeze all but the decoder: the encoder (and so every latent it emits) stays as it is, and
    the normalization statistics are buffers fit_codec keeps when it fine-tunes."""
    for name, param in codec.named_parameters():
        param.requires_grad_(name.startswith("decoder."))
    return codec


def with_new_decoder(codec: MotionCodec, config: MotionCodecConfig) -> MotionCodec:
    """A copy of ``codec`` (encoder, window head, normalization) with a freshly initialised decoder of
    ``config``'s size; ``config`` may differ from the codec's in the decoder's size only."""
    if dataclasses.replace(config, decoder_hidden=codec.config.decoder_hidden,
                           decoder_depth=codec.config.decoder_depth) != codec.config:
        raise ValueError(f"with_new_decoder: only the decoder's size may change, got {config} for {codec.config}")
    new = MotionCodec(config)
    new.load_state_dict({k: v for k, v in codec.state_dict().items() if not k.startswith("decoder.")}, strict=False)
    new.training_report = dict(codec.training_report)
    return new


def same_latents(a: MotionCodec, b: MotionCodec, ref: np.ndarray, proprio: np.ndarray) -> bool:
    """Whether two codecs encode these samples to the same latents, bit for bit."""
    with torch.no_grad():
        r, p = torch.as_tensor(ref), torch.as_tensor(proprio)
        return bool(torch.equal(a.encode(r, p), b.encode(r, p)))
