"""The diffusion process, kept apart from the network.

A DDPM forward process with the ``squaredcos_cap_v2`` (cosine, Nichol & Dhariwal 2021)
beta schedule over ``num_train_timesteps`` steps, x0-prediction, and a DDIM sampler
(Song et al. 2020) with configurable steps and eta. The schedule knows nothing about
transformers: the sampler calls ``denoise(z_tau, tau, clean) -> x0_hat``.

Training-time RTC (Black et al. 2025) lives here too: per example a prefix length
M ~ U{0..max_prefix}; the first M frames of z_tau are the clean z_0, flagged clean, and the
loss covers frames M+1..H only. The sampler takes a clean prefix and writes it back
exactly into z before every network call and into the output, so it is reproduced
bit-exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from omega0.registry import unknown_name

SCHEDULES = ("squaredcos_cap_v2", "linear", "scaled_linear")


def check_noise_scale(scale: float, name: str = "sample_noise_scale") -> float:
    """`scale` once it is a sampling temperature in [0, 1]: DDIM starts from N(0, scale²). ValueError naming
    `name` (the setting as its user wrote it) otherwise."""
    if not 0 <= scale <= 1:
        raise ValueError(f"{name} must be in [0, 1], got {scale}")
    return scale


def policy_noise_scale(policy, scale: float | None = None) -> float:
    """The sampling temperature to use: `scale` when given, else the policy's own (its checkpoint's
    `sample_noise_scale`, a remote server's advertised one), else 1."""
    return float(getattr(policy, "sample_noise_scale", 1.0) if scale is None else scale)


@dataclass(frozen=True)
class DiffusionConfig:
    schedule: str = "squaredcos_cap_v2"
    num_train_timesteps: int = 1000
    beta_start: float = 1e-4  # linear schedules only
    beta_end: float = 0.02
    sample_steps: int = 10
    eta: float = 0.0
    # Training timesteps: a share drawn from the top of the schedule, the rest uniform. At high
    # noise x0 can only come from the condition, so that is where the observation is learned;
    # uniform sampling spends ~80 % of steps where copying z_tau is nearly enough.
    high_noise_share: float = 0.5
    high_noise_from: float = 0.8  # "high" = t >= high_noise_from * num_train_timesteps
    # Deployment's sampling temperature: DDIM starts from N(0, sample_noise_scale²). Below 1 trades
    # the chunk's sample variance for precision (0: deterministic, near the conditional mean).
    sample_noise_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.schedule not in SCHEDULES:
            raise unknown_name("beta schedule", self.schedule, SCHEDULES, ValueError)
        if self.num_train_timesteps < 2:
            raise ValueError("num_train_timesteps must be >= 2")
        if not 1 <= self.sample_steps <= self.num_train_timesteps:
            raise ValueError(f"sample_steps must be in [1, {self.num_train_timesteps}], got {self.sample_steps}")
        if self.eta < 0:
            raise ValueError(f"eta must be >= 0, got {self.eta}")
        check_noise_scale(self.sample_noise_scale)
        if not 0 <= self.high_noise_share <= 1 or not 0 <= self.high_noise_from < 1:
            raise ValueError(f"need 0 <= high_noise_share <= 1 and 0 <= high_noise_from < 1, got "
                             f"{self.high_noise_share}, {self.high_noise_from}")


def make_betas(config: DiffusionConfig) -> torch.Tensor:
    n = config.num_train_timesteps
    if config.schedule == "squaredcos_cap_v2":

        def abar(t: float) -> float:
            return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

        betas = [min(1 - abar((i + 1) / n) / abar(i / n), 0.999) for i in range(n)]
        return torch.tensor(betas, dtype=torch.float64, device="cpu")
    if config.schedule == "linear":
        return torch.linspace(config.beta_start, config.beta_end, n, dtype=torch.float64, device="cpu")
    return torch.linspace(config.beta_start**0.5, config.beta_end**0.5, n, dtype=torch.float64, device="cpu") ** 2


DenoiseFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


class NoiseSchedule:
    """DDPM forward process q(z_tau | z_0) and the DDIM reverse process."""

    def __init__(self, config: DiffusionConfig) -> None:
        self.config = config
        self.alphas_cumprod = torch.cumprod(1.0 - make_betas(config), dim=0)  # float64 (T,)

    @property
    def num_train_timesteps(self) -> int:
        return self.config.num_train_timesteps

    def sample_timesteps(self, batch: int, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
        """Training timesteps (B,): U{0..T-1}, with a `high_noise_share` drawn from U{T_hi..T-1}."""
        T = self.num_train_timesteps
        t = torch.randint(0, T, (batch,), generator=generator, device=device)
        share = self.config.high_noise_share
        if share > 0:
            lo = int(self.config.high_noise_from * T)
            hi = torch.randint(lo, T, (batch,), generator=generator, device=device)
            pick = torch.rand(batch, generator=generator, device=device) < share
            t = torch.where(pick, hi, t)
        return t

    def add_noise(self, z0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """z_tau = sqrt(abar) z_0 + sqrt(1 - abar) eps, with t (B,) long."""
        abar = self.alphas_cumprod.to(z0.device)[t].to(z0.dtype).view(-1, *([1] * (z0.dim() - 1)))
        return abar.sqrt() * z0 + (1 - abar).sqrt() * noise

    def ddim_timesteps(self, steps: int) -> list[int]:
        """Descending timesteps, 'trailing' spacing (the first is T-1, so sampling starts at pure noise)."""
        if not 1 <= steps <= self.num_train_timesteps:
            raise ValueError(f"DDIM steps must be in [1, {self.num_train_timesteps}], got {steps}")
        ratio = self.num_train_timesteps / steps
        return [int(round(self.num_train_timesteps - i * ratio)) - 1 for i in range(steps)]

    def ddim_coefficients(self, steps: int, eta: float) -> list[tuple[int, float, float, float]]:
        """Per DDIM step (t, c_z, c_x0, sigma), from the float64 schedule: z_next = c_z z + c_x0 x0_hat
        (+ sigma eps). The same update as eps = (z - sqrt(a_t) x0) / sqrt(1 - a_t),
        z_next = sqrt(a_prev) x0 + sqrt(1 - a_prev - sigma^2) eps."""
        abar = self.alphas_cumprod
        ts = self.ddim_timesteps(steps)
        out = []
        for i, t in enumerate(ts):
            a_t = float(abar[t])
            a_prev = float(abar[ts[i + 1]]) if i + 1 < len(ts) else 1.0
            sigma = eta * math.sqrt(max((1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev), 0.0))
            dir_coef = math.sqrt(max(1 - a_prev - sigma**2, 0.0))
            c_z = dir_coef / math.sqrt(1 - a_t)
            out.append((t, c_z, math.sqrt(a_prev) - c_z * math.sqrt(a_t), sigma))
        return out

    @torch.no_grad()
    def ddim_sample(
        self,
        denoise: DenoiseFn,
        noise: torch.Tensor,
        steps: int | None = None,
        eta: float | None = None,
        prefix: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Run DDIM from ``noise`` (B, H, A). ``denoise(z, t (B,), clean (B, H) bool) -> x0_hat``.

        ``prefix`` (B, M, A): clean frames kept exactly at every step and in the output.
        Deterministic given ``noise`` (and ``generator`` when eta > 0). The coefficients come
        from the float64 schedule; the update runs in the noise's dtype (``ddim_sample_reference``
        is the all-float64 loop it is tested against).
        """
        steps = self.config.sample_steps if steps is None else steps
        eta = self.config.eta if eta is None else eta
        B = noise.shape[0]
        prefix, clean = _rtc_prefix(prefix, noise)
        M = 0 if prefix is None else prefix.shape[1]
        coefs = self.ddim_coefficients(steps, eta)
        z = noise.clone()
        for i, (t, c_z, c_x0, sigma) in enumerate(coefs):
            if M:
                z[:, :M] = prefix
            x0 = denoise(z, torch.full((B,), t, dtype=torch.long, device=noise.device), clean)
            z_next = torch.add(x0 * c_x0, z, alpha=c_z)
            if eta > 0 and i + 1 < len(coefs):
                eps = torch.randn(z.shape, generator=generator, dtype=torch.float64, device=z.device)
                z_next = z_next + (sigma * eps).to(z.dtype)
            z = z_next
        if M:
            z[:, :M] = prefix
        return z

    @torch.no_grad()
    def ddim_sample_reference(
        self,
        denoise: DenoiseFn,
        noise: torch.Tensor,
        steps: int | None = None,
        eta: float | None = None,
        prefix: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """The DDIM loop as first written (every update in float64): the numerical reference for
        ``ddim_sample`` and the baseline of benchmarks/inference.py."""
        steps = self.config.sample_steps if steps is None else steps
        eta = self.config.eta if eta is None else eta
        B = noise.shape[0]
        prefix, clean = _rtc_prefix(prefix, noise)
        M = 0 if prefix is None else prefix.shape[1]
        abar = self.alphas_cumprod.to(noise.device)
        ts = self.ddim_timesteps(steps)
        z = noise.clone()
        for i, t in enumerate(ts):
            if M:
                z[:, :M] = prefix
            tt = torch.full((B,), t, dtype=torch.long, device=noise.device)
            x0 = denoise(z, tt, clean)
            a_t = abar[t]
            a_prev = abar[ts[i + 1]] if i + 1 < len(ts) else torch.ones((), dtype=abar.dtype, device=abar.device)
            eps = (z.double() - a_t.sqrt() * x0.double()) / (1 - a_t).sqrt()
            sigma = eta * ((1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev)).clamp(min=0).sqrt()
            dir_coef = (1 - a_prev - sigma**2).clamp(min=0).sqrt()
            z_next = a_prev.sqrt() * x0.double() + dir_coef * eps
            if eta > 0 and i + 1 < len(ts):
                z_next = z_next + sigma * torch.randn(z.shape, generator=generator, dtype=torch.float64,
                                                      device=z.device)
            z = z_next.to(noise.dtype)
        if M:
            z[:, :M] = prefix
        return z


def _rtc_prefix(prefix: torch.Tensor | None, noise: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor]:
    """The sampler's clean prefix in the noise's dtype (checked against noise (B, H, A)) and the
    (B, H) clean-frame flags it sets."""
    B, H, A = noise.shape
    clean = torch.zeros(B, H, dtype=torch.bool, device=noise.device)
    if prefix is None:
        return None, clean
    M = prefix.shape[1]
    if prefix.shape[0] != B or prefix.shape[2] != A or M > H:
        raise ValueError(f"RTC prefix has shape {tuple(prefix.shape)}; expected ({B}, M <= {H}, {A})")
    clean[:, :M] = True
    return prefix.to(noise.dtype), clean


def sample_rtc_prefix(batch: int, max_prefix: int, horizon: int, generator: torch.Generator | None = None,
                      device=None) -> torch.Tensor:
    """Per-example prefix lengths M ~ U{0..max_prefix} (B,) long, M < horizon."""
    hi = min(max_prefix, horizon - 1)
    return torch.randint(0, hi + 1, (batch,), generator=generator, device=device)


def prefix_mask(prefix_len: torch.Tensor, horizon: int) -> torch.Tensor:
    """(B, H) bool, True on the first prefix_len[b] frames (the clean ones)."""
    return torch.arange(horizon, device=prefix_len.device)[None, :] < prefix_len[:, None]


def x0_loss(x0_hat: torch.Tensor, z0: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """MSE on x0 over frames with weight (B, H) 1 (others contribute nothing, not even gradient)."""
    w = weight.to(x0_hat.dtype)[..., None]  # (B, H, 1)
    err = (x0_hat - z0) ** 2 * w
    denom = (w.sum() * z0.shape[-1]).clamp(min=1.0)
    return err.sum() / denom
