"""Smooth synthetic whole-body-like action chunks, for tests and the tokenizer benchmark.

A stand-in for normalized real chunks (H, 66) at 30 Hz: the 64 latent dimensions are
mean-0/std-1-like mixtures of a few shared slow motion factors (a body moves as a whole,
so latent dimensions are correlated) with periods of 0.7-4 s; the 2 hand commands are in
[0, 1] and open/close with a smooth ramp now and then. This is a simplification: real
controller latents may carry more high-frequency content, so measure on a real dataset
with `omega0 tokenizer eval` before trusting the numbers it gives.
"""

from __future__ import annotations

import numpy as np

from omega0.data.keys import FPS
from omega0.embodiment import HAND_COMMAND_DIM, LATENT_DIM


def smooth_chunks(
    n: int,
    horizon: int = 25,
    rng: np.random.Generator | None = None,
    factors: int = 8,
    noise: float = 0.0,
    fps: int = FPS,
) -> np.ndarray:
    """(n, horizon, 66) float32 normalized chunks; `noise` adds i.i.d. Gaussian jitter."""
    rng = rng or np.random.default_rng(0)
    t = np.arange(horizon) / fps  # seconds, (H,)
    period = rng.uniform(0.7, 4.0, size=(n, factors, 1))
    phase = rng.uniform(0, 2 * np.pi, size=(n, factors, 1))
    amp = rng.uniform(0.3, 1.0, size=(n, factors, 1))
    z = amp * np.sin(2 * np.pi * t[None, None, :] / period + phase)  # (n, factors, H)
    mix = rng.normal(0, 1 / np.sqrt(factors), size=(n, LATENT_DIM, factors))
    offset = rng.normal(0, 0.6, size=(n, LATENT_DIM, 1))
    latent = np.einsum("ndf,nfh->ndh", mix, z) + offset  # (n, 64, H)
    # Hands: a level in [0, 1] with an optional smooth ramp (a grasp or a release) inside the chunk.
    start = rng.uniform(0, 1, size=(n, HAND_COMMAND_DIM, 1))
    end = np.where(rng.uniform(size=(n, HAND_COMMAND_DIM, 1)) < 0.3, rng.uniform(0, 1, size=(n, HAND_COMMAND_DIM, 1)),
                   start)
    center = rng.uniform(0, t[-1] if horizon > 1 else 1.0, size=(n, HAND_COMMAND_DIM, 1))
    ramp = 1 / (1 + np.exp(-(t[None, None, :] - center) / 0.12))  # (n, 2, H)
    hand = start + (end - start) * ramp
    chunk = np.concatenate([latent, hand], axis=1).transpose(0, 2, 1)  # (n, H, 66)
    if noise > 0:
        chunk = chunk + rng.normal(0, noise, size=chunk.shape)
    return chunk.astype(np.float32)
