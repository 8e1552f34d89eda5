"""Offline diagnostics of an Omega0Policy on normalized training batches.

Does the action DiT use its observation? The x0 error at low noise is small for any DiT (the
noisy chunk nearly gives the answer away); at high noise the input is nearly pure noise, so
the x0 prediction can only come from the condition. Compare it with what needs no
observation at all:

    x0_by_timestep      MSE of x0_hat(z_t, t) vs z_0 at fixed t (the loss curve over t)
    x0_high_noise       the same, t ~ U{0.9 T .. T-1} ([900, 999] for T = 1000): the
                        conditional part. A DiT that ignores its observation scores
                        baseline_mean here.
    sampled_chunk       MSE of a DDIM-sampled chunk (sample_actions), mean over N samples
    mean_of_samples     MSE of the mean of N sampled chunks (sample variance averaged out)
    baseline_mean       predict the mean: 0 in the normalized latent dims, the normalized
                        mean of the hand commands in the hand dims
    baseline_hold_last  repeat the chunk's first frame a_t (the action being executed at t)

Every number is an MSE in normalized action units, separately for the latent dims (the
first 64) and the hand dims (the last 2), over the valid (non-pad) frames of the chunk. No RTC
prefix: every frame is noisy (clean all False). Batches are as the trainer's `collate` gives
them (normalized state and action, `action_is_pad`, cached features or raw views).

Random draws (noise, timesteps) come from a `torch.Generator` on the CPU, so a result
depends only on the policy, the batch and the seed. The per-batch functions do not change
the policy's train/eval mode (call them in eval mode); `evaluate` sets eval mode itself.

    gen = torch.Generator().manual_seed(0)
    r = evaluate_batch(policy, batch, samples=4, generator=gen)
    r["x0_high_noise"]["latent"], r["baseline_mean"]["latent"]
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import torch

from omega0.data.keys import ACTION, STATE
from omega0.embodiment import ACTION_DIM, LATENT_DIM

GROUPS = ("latent", "hand")
TIMESTEP_FRACTIONS = (0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0)  # -> 0, 100, 300, 500, 700, 900, 999 for T = 1000
HIGH_NOISE_FRACTION = 0.9  # x0_high_noise: t in [0.9 T, T - 1]
HAND_FALLBACK = 0.5  # normalized hand command when the norm stats carry no action mean

Errors = dict[str, float]  # {"latent": mse, "hand": mse}


def default_timesteps(num_train_timesteps: int) -> tuple[int, ...]:
    """(0, 100, 300, 500, 700, 900, 999) for T = 1000; the same fractions of any T."""
    T = int(num_train_timesteps)
    return tuple(sorted({min(int(round(f * T)), T - 1) for f in TIMESTEP_FRACTIONS}))


def high_noise_range(num_train_timesteps: int) -> tuple[int, int]:
    """The inclusive timestep range of x0_high_noise: (900, 999) for T = 1000."""
    T = int(num_train_timesteps)
    return min(int(round(HIGH_NOISE_FRACTION * T)), T - 1), T - 1


# ------------------------------------------------------------------------------ the pieces
def split_mse(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> Errors:
    """MSE over valid frames, {"latent": dims [:64], "hand": dims [64:]}; NaN when no frame is valid.

    pred, target (B, H, 66); valid (B, H) bool.
    """
    err = (pred.float() - target.float()) ** 2  # (B, H, A)
    w = valid.to(err.dtype)[..., None]  # (B, H, 1)
    n = float(valid.sum())
    if n == 0:
        return {g: math.nan for g in GROUPS}
    lat = float((err[..., :LATENT_DIM] * w).sum()) / (n * LATENT_DIM)
    hand = float((err[..., LATENT_DIM:] * w).sum()) / (n * (err.shape[-1] - LATENT_DIM))
    return {"latent": lat, "hand": hand}


def valid_frames(batch: Mapping, device=None) -> torch.Tensor:
    """(B, H) bool: the chunk frames that are not padding past the episode's end."""
    a = torch.as_tensor(batch[ACTION])
    if "action_is_pad" in batch:
        return ~torch.as_tensor(batch["action_is_pad"]).bool().to(device or a.device)
    return torch.ones(a.shape[:2], dtype=torch.bool, device=device or a.device)


@dataclass
class Conditioned:
    """A batch after the observation encoders, the predictor and the fusion (done once)."""

    z0: torch.Tensor  # (B, H, 66) normalized target chunk
    valid: torch.Tensor  # (B, H) bool
    cond: torch.Tensor
    cond_mask: torch.Tensor
    pooled: torch.Tensor


@torch.no_grad()
def condition_batch(policy, batch: Mapping) -> Conditioned:
    """Encode the batch's observation and run `policy.condition` (state: the batch's normalized state)."""
    dev = policy.device
    z0 = torch.as_tensor(batch[ACTION]).to(dev).float()  # (B, H, A)
    feats = policy.encode_observation(batch)
    state = torch.as_tensor(batch[STATE]).to(dev).float() if policy.config.use_state else None
    cond, cmask, pooled, _ = policy.condition(feats, state, video=False)
    return Conditioned(z0=z0, valid=valid_frames(batch, dev), cond=cond, cond_mask=cmask, pooled=pooled)


def _generator(generator: torch.Generator | None) -> torch.Generator:
    return generator if generator is not None else torch.Generator().manual_seed(0)


@torch.no_grad()
def _x0_error(policy, c: Conditioned, t: torch.Tensor, generator: torch.Generator) -> Errors:
    noise = torch.randn(c.z0.shape, generator=generator).to(c.z0.device)  # CPU draw: device-independent
    t = t.to(c.z0.device)
    z_t = policy.schedule.add_noise(c.z0, noise, t)
    clean = torch.zeros(c.z0.shape[:2], dtype=torch.bool, device=c.z0.device)  # no RTC prefix
    x0_hat = policy.dit(z_t, t, clean, c.cond, c.cond_mask, c.pooled)
    return split_mse(x0_hat, c.z0, c.valid)


def _check_timesteps(policy, timesteps: Iterable[int]) -> list[int]:
    T = policy.schedule.num_train_timesteps
    ts = [int(t) for t in timesteps]
    bad = [t for t in ts if not 0 <= t < T]
    if bad:
        raise ValueError(f"timesteps {bad} are outside [0, {T - 1}]")
    return ts


# ------------------------------------------------------------------------------ the numbers
@torch.no_grad()
def x0_errors(policy, batch: Mapping, timesteps: Sequence[int] | None = None, *,
              generator: torch.Generator | None = None, conditioned: Conditioned | None = None) -> dict[int, Errors]:
    """{t: x0 MSE} with every example noised to the same t (default `default_timesteps`)."""
    g = _generator(generator)
    c = conditioned if conditioned is not None else condition_batch(policy, batch)
    ts = _check_timesteps(policy, default_timesteps(policy.schedule.num_train_timesteps) if timesteps is None
                          else timesteps)
    B = c.z0.shape[0]
    return {t: _x0_error(policy, c, torch.full((B,), t, dtype=torch.long), g) for t in ts}


@torch.no_grad()
def x0_error_high_noise(policy, batch: Mapping, *, generator: torch.Generator | None = None,
                        conditioned: Conditioned | None = None, draws: int = 1) -> Errors:
    """x0 MSE at t ~ U{900..999} per example (`high_noise_range`): the conditional part.

    `draws` independent (t, noise) draws per example, averaged.
    """
    g = _generator(generator)
    c = conditioned if conditioned is not None else condition_batch(policy, batch)
    lo, hi = high_noise_range(policy.schedule.num_train_timesteps)
    B = c.z0.shape[0]
    errs = [_x0_error(policy, c, torch.randint(lo, hi + 1, (B,), generator=g), g) for _ in range(max(1, draws))]
    return {k: sum(e[k] for e in errs) / len(errs) for k in GROUPS}


@torch.no_grad()
def sample_chunks(policy, batch: Mapping, samples: int = 1, *, generator: torch.Generator | None = None,
                  steps: int | None = None, noise_scale: float = 1.0) -> torch.Tensor:
    """(N, B, H, 66) normalized chunks from `policy.sample_actions` on the batch as it is (it takes
    the normalized state, as compute_loss does), DDIM's starting noise drawn from `generator`
    and scaled by `noise_scale` (the sampling temperature)."""
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    g = _generator(generator)
    B, H, A = torch.as_tensor(batch[ACTION]).shape
    out = [policy.sample_actions(batch, noise=noise_scale * torch.randn(B, H, A, generator=g), steps=steps)
           for _ in range(samples)]
    return torch.stack(out)  # (N, B, H, A)


@torch.no_grad()
def sampled_chunk_mse(policy, batch: Mapping, *, samples: int = 1, generator: torch.Generator | None = None,
                      chunks: torch.Tensor | None = None) -> Errors:
    """MSE of a sampled chunk, averaged over `samples` samples (or the given `chunks` (N, B, H, 66))."""
    chunks = sample_chunks(policy, batch, samples, generator=generator) if chunks is None else chunks
    target = torch.as_tensor(batch[ACTION]).to(chunks.device).float()
    valid = valid_frames(batch, chunks.device)
    errs = [split_mse(c, target, valid) for c in chunks]
    return {k: sum(e[k] for e in errs) / len(errs) for k in GROUPS}


@torch.no_grad()
def mean_of_samples_mse(policy, batch: Mapping, *, samples: int = 4, generator: torch.Generator | None = None,
                        chunks: torch.Tensor | None = None) -> Errors:
    """MSE of the mean of `samples` sampled chunks (or of the given `chunks` (N, B, H, 66))."""
    chunks = sample_chunks(policy, batch, samples, generator=generator) if chunks is None else chunks
    target = torch.as_tensor(batch[ACTION]).to(chunks.device).float()
    return split_mse(chunks.mean(0), target, valid_frames(batch, chunks.device))


def mean_action(norm_stats) -> torch.Tensor:
    """(66,) the "predict the mean" action in normalized units.

    Latent dims: exactly 0 (mean-std normalization). Hand dims: the norm stats' action mean,
    normalized (the mean over the frames the stats were computed from — the training run's
    datasets, held-out episodes included); 0.5 only when the stats carry no action mean.
    """
    out = torch.zeros(ACTION_DIM)
    mean = getattr(getattr(norm_stats, "action", None), "mean", None)
    if mean is None:
        out[LATENT_DIM:] = HAND_FALLBACK
    else:
        norm = norm_stats.normalize_action(torch.as_tensor(mean).double())  # (66,)
        out[LATENT_DIM:] = torch.as_tensor(norm)[LATENT_DIM:].float()
    return out


def mean_baseline(policy, batch: Mapping) -> Errors:
    """MSE of predicting `mean_action(policy.norm_stats)` at every frame."""
    target = torch.as_tensor(batch[ACTION]).float()
    pred = mean_action(policy.norm_stats).to(target.device).expand_as(target)
    return split_mse(pred, target, valid_frames(batch))


def hold_last_baseline(batch: Mapping) -> Errors:
    """MSE of repeating the chunk's first frame a_t (the action executed at t) over the chunk."""
    target = torch.as_tensor(batch[ACTION]).float()
    pred = target[:, :1].expand_as(target)  # (B, H, A): a_t everywhere
    return split_mse(pred, target, valid_frames(batch))


# ------------------------------------------------------------------------------ all of it
METRICS = ("x0_high_noise", "sampled_chunk", "mean_of_samples", "baseline_mean", "baseline_hold_last")


@torch.no_grad()
def evaluate_batch(policy, batch: Mapping, *, timesteps: Sequence[int] | None = None, samples: int = 4,
                   generator: torch.Generator | None = None, high_noise_draws: int = 1,
                   noise_scale: float = 1.0) -> dict:
    """Every diagnostic on one batch.

    Returns {"frames": valid frames, "x0_by_timestep": {t: Errors}, "x0_high_noise",
    "sampled_chunk", "mean_of_samples", "baseline_mean", "baseline_hold_last": Errors}.
    `samples=0` skips sampling (the two sampled entries are then absent): the cheap part,
    for training-time validation. Chunks are sampled at temperature `noise_scale`.
    """
    g = _generator(generator)
    c = condition_batch(policy, batch)
    out = {"frames": int(c.valid.sum()),
           "x0_by_timestep": x0_errors(policy, batch, timesteps, generator=g, conditioned=c),
           "x0_high_noise": x0_error_high_noise(policy, batch, generator=g, conditioned=c, draws=high_noise_draws)}
    if samples > 0:
        chunks = sample_chunks(policy, batch, samples, generator=g, noise_scale=noise_scale)
        out["sampled_chunk"] = sampled_chunk_mse(policy, batch, chunks=chunks)
        out["mean_of_samples"] = mean_of_samples_mse(policy, batch, chunks=chunks)
    out["baseline_mean"] = mean_baseline(policy, batch)
    out["baseline_hold_last"] = hold_last_baseline(batch)
    return out


def aggregate(results: Sequence[dict]) -> dict:
    """Pool `evaluate_batch` results: every error weighted by its batch's valid frames (exact
    pooled MSE); "frames" summed."""
    results = [r for r in results if r["frames"] > 0]
    if not results:
        return {"frames": 0}
    n = sum(r["frames"] for r in results)

    def pool(get) -> Errors:
        return {k: sum(get(r)[k] * r["frames"] for r in results) / n for k in GROUPS}

    ts = results[0]["x0_by_timestep"]
    out: dict = {"frames": n, "x0_by_timestep": {t: pool(lambda r, t=t: r["x0_by_timestep"][t]) for t in ts}}
    for m in METRICS:
        if m in results[0]:
            out[m] = pool(lambda r, m=m: r[m])
    return out


@torch.no_grad()
def evaluate(policy, batches: Iterable[Mapping], *, seed: int = 0, timesteps: Sequence[int] | None = None,
             samples: int = 4, high_noise_draws: int = 1, noise_scale: float = 1.0) -> dict:
    """`evaluate_batch` on every batch with one generator seeded by `seed`, pooled (`aggregate`).

    Runs in eval mode and restores the policy's mode afterwards.
    """
    g = torch.Generator().manual_seed(int(seed))
    was_training = policy.training
    policy.eval()
    try:
        res = [evaluate_batch(policy, b, timesteps=timesteps, samples=samples, generator=g,
                              high_noise_draws=high_noise_draws, noise_scale=noise_scale) for b in batches]
    finally:
        policy.train(was_training)
    return aggregate(res)


def sampled_action_mse(policy, batch) -> float:
    """MSE (normalized units, valid frames) of DDIM-sampled chunks against the data's chunks.

    sample_actions takes the batch as it is (normalized state, cached features or raw views), as
    compute_loss does.
    """
    pred = policy.sample_actions(batch)  # (B, H, 66) normalized
    target = batch[ACTION].to(pred.device).float()
    valid = ~batch["action_is_pad"].to(pred.device).bool() if "action_is_pad" in batch else torch.ones(
        target.shape[:2], dtype=torch.bool, device=pred.device)
    err = ((pred - target) ** 2).mean(-1)  # (B, H)
    return float((err * valid).sum() / valid.sum().clamp(min=1))
