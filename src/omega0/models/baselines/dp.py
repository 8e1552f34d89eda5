"""Diffusion Policy (Chi et al. 2023): a conditional 1-D temporal U-Net that denoises action
chunks, conditioned (FiLM) on a ResNet-18-style image encoder with spatial-softmax keypoints
and on the robot state; adapted to the humanoid action (64 latent + 2 hand commands) and
ω-0's chunk length H.

    condition  c = [spatial_softmax(ResNet(crop(image))) -> linear, normalized state]
    training   eps ~ N(0, I), t ~ U{0..T-1}, z_t = sqrt(abar_t) a + sqrt(1 - abar_t) eps:
               loss = || a - U-Net(z_t, t, c) ||^2 (prediction="sample", the default), or
               || eps - U-Net(z_t, t, c) ||^2 (prediction="epsilon", the published default);
               padded frames excluded; DDPM, squared-cosine betas, T = 100 (the paper's)
    inference  DDIM (eta 0) from ``noise`` in ``steps`` steps (default sample_steps = 10);
               deterministic given ``noise``; x0 clipped to +-clip_sample each step

Why x0 by default: the original code offers both targets. With epsilon, x0 = (z - sqrt(1 - abar) eps_hat)
/ sqrt(abar) multiplies the U-Net's error by 1 / sqrt(abar) = 2,000 at DDIM's first step (t = 99), and
on this machine's budgets the U-Net never learned eps = z there closely enough: on a toy batch of 8
chunks the `sim` preset's sampled chunks stayed pinned at the clip bound (MSE 23 after 300 steps)
where x0-prediction memorized them (MSE 0.007); `experiments/dp_prediction.py` measures it.

Timing contract, as run by the receding-horizon executor (H = 25, execute K, prefix M):

    step          t   ...   t+K-1 | t+K ... t+K+M-1 | ...        t+H-1
    observed      o_t, s_t        (one observation step; no language input)
    predicted     a_t ............................................ a_t+H-1
    executed      a_t ... a_t+K-1
    next prefix                   | a_t+K .. a_t+K+M-1  -> inpainted into the next chunk

The executor's clean prefix (B, M, 66) is inpainted: before every U-Net call the first M
frames of the sample are replaced by the prefix noised to that step's level (with the
matching part of ``noise``), and the result holds the prefix exactly. The network is never
trained on a prefix (Diffusion Policy has no RTC); this only makes the new chunk continue
the executed one.

SIMPLIFICATIONS: one observation step (Diffusion Policy uses two; our executor gives one);
no ImageNet-pretrained weights (see common.py), so the encoder trains from scratch with
GroupNorm; the U-Net's up path resizes to each skip's length, so any H works unpadded.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from omega0.models.baselines.common import (
    BaselineIOConfig,
    BaselinePolicy,
    ResNetBackbone,
    ResNetConfig,
    batch_size,
    check_io_fields,
    prepare_images,
    sinusoidal,
)
from omega0.models.diffusion import DiffusionConfig, NoiseSchedule
from omega0.registry import lookup


def _dp_diffusion() -> DiffusionConfig:
    return DiffusionConfig(schedule="squaredcos_cap_v2", num_train_timesteps=100, sample_steps=10, eta=0.0,
                           high_noise_share=0.0)


@dataclass(frozen=True)
class DPConfig(BaselineIOConfig):
    crop_size: int | None = 84  # random crop in training, centre crop otherwise (None: no crop)
    backbone: ResNetConfig = field(default_factory=ResNetConfig)
    keypoints: int = 32  # spatial-softmax keypoints
    image_feature_dim: int = 64
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    group_size: int = 8  # GroupNorm groups of the U-Net = channels // group_size
    step_embed_dim: int = 128
    diffusion: DiffusionConfig = field(default_factory=_dp_diffusion)
    clip_sample: float | None = 5.0  # |x0| bound in normalized units while sampling (None: off)
    # What the U-Net predicts: "sample" (the clean chunk x0) or "epsilon" (the noise, Diffusion
    # Policy's published default; see the module docstring for why it is not ours).
    prediction: str = "sample"

    def __post_init__(self) -> None:
        errors = check_io_fields(self)
        for name in ("keypoints", "image_feature_dim", "kernel_size", "group_size", "step_embed_dim"):
            if getattr(self, name) < 1:
                errors.append(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.down_dims or min(self.down_dims) < 1:
            errors.append(f"down_dims must be positive channel counts, got {self.down_dims}")
        if self.kernel_size % 2 == 0:
            errors.append(f"kernel_size must be odd, got {self.kernel_size}")
        if self.step_embed_dim % 2:
            errors.append(f"step_embed_dim must be even, got {self.step_embed_dim}")
        if self.crop_size is not None and not 16 <= self.crop_size <= self.image_size:
            errors.append(f"crop_size must be None or in [16, image_size={self.image_size}], got {self.crop_size}")
        side = self.crop_size or self.image_size
        if side >= 16 and self.backbone.grid(side) < 1:
            errors.append(f"a {side} px input is too small for the backbone")
        if self.prediction not in ("epsilon", "sample"):
            errors.append(f"prediction must be 'epsilon' or 'sample', got {self.prediction!r}")
        if self.clip_sample is not None and self.clip_sample <= 0:
            errors.append(f"clip_sample must be None or > 0, got {self.clip_sample}")
        if errors:
            raise ValueError("invalid DPConfig: " + "; ".join(errors))



# ------------------------------------------------------------------------------ network
class SpatialSoftmax(nn.Module):
    """(B, C, h, w) -> (B, 2K): the expected (x, y) in [-1, 1] of K learned keypoint maps."""

    def __init__(self, channels: int, keypoints: int) -> None:
        super().__init__()
        self.to_maps = nn.Conv2d(channels, keypoints, 1)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        B, _, h, w = f.shape
        maps = self.to_maps(f).flatten(2).softmax(-1)  # (B, K, h*w)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h, device=f.device), torch.linspace(-1, 1, w, device=f.device),
                                indexing="ij")
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # (h*w, 2)
        return (maps @ grid).flatten(1)  # (B, 2K)


def _gn(c: int, group_size: int) -> nn.GroupNorm:
    g = max(1, c // group_size)
    while c % g:
        g -= 1
    return nn.GroupNorm(g, c)


class ConvBlock1d(nn.Sequential):
    def __init__(self, cin: int, cout: int, k: int, group_size: int) -> None:
        super().__init__(nn.Conv1d(cin, cout, k, padding=k // 2), _gn(cout, group_size), nn.Mish())


class FiLMResBlock1d(nn.Module):
    """conv -> FiLM(scale, shift from the condition) -> conv, plus a residual path."""

    def __init__(self, cin: int, cout: int, cond_dim: int, k: int, group_size: int) -> None:
        super().__init__()
        self.conv1 = ConvBlock1d(cin, cout, k, group_size)
        self.conv2 = ConvBlock1d(cout, cout, k, group_size)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.conv1(x)  # (B, C, L)
        scale, shift = self.film(cond)[..., None].chunk(2, dim=1)  # (B, C, 1) each
        h = self.conv2(h * (1 + scale) + shift)
        return h + self.skip(x)


class TemporalUNet1d(nn.Module):
    """Noisy chunk (B, L, A), timesteps (B,), condition (B, C) -> predicted noise (B, L, A)."""

    def __init__(self, action_dim: int, cond_dim: int, dims: tuple[int, ...], k: int, group_size: int,
                 step_dim: int) -> None:
        super().__init__()
        self.step_dim = step_dim
        self.step_mlp = nn.Sequential(nn.Linear(step_dim, 4 * step_dim), nn.Mish(), nn.Linear(4 * step_dim, step_dim))
        c = cond_dim + step_dim
        self.down = nn.ModuleList()
        cin = action_dim
        for i, d in enumerate(dims):
            self.down.append(nn.ModuleList([
                FiLMResBlock1d(cin, d, c, k, group_size), FiLMResBlock1d(d, d, c, k, group_size),
                nn.Conv1d(d, d, 3, stride=2, padding=1) if i < len(dims) - 1 else nn.Identity(),
            ]))
            cin = d
        self.mid = nn.ModuleList([FiLMResBlock1d(dims[-1], dims[-1], c, k, group_size) for _ in range(2)])
        self.up = nn.ModuleList()
        for i in reversed(range(len(dims) - 1)):
            self.up.append(nn.ModuleList([
                nn.Conv1d(dims[i + 1], dims[i + 1], 3, padding=1),  # after resizing to the skip's length
                FiLMResBlock1d(dims[i + 1] + dims[i], dims[i], c, k, group_size),
                FiLMResBlock1d(dims[i], dims[i], c, k, group_size),
            ]))
        self.out = nn.Sequential(ConvBlock1d(dims[0], dims[0], k, group_size), nn.Conv1d(dims[0], action_dim, 1))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        c = torch.cat([self.step_mlp(sinusoidal(t, self.step_dim)), cond], dim=-1)  # (B, step + cond)
        h = x.transpose(1, 2)  # (B, A, L)
        skips = []
        for res1, res2, down in self.down:
            h = res2(res1(h, c), c)
            skips.append(h)
            h = down(h)
        for block in self.mid:
            h = block(h, c)
        skips.pop()  # the deepest level feeds the middle directly
        for conv, res1, res2 in self.up:
            skip = skips.pop()
            h = conv(F.interpolate(h, size=skip.shape[-1], mode="nearest"))
            h = res2(res1(torch.cat([h, skip], dim=1), c), c)
        return self.out(h).transpose(1, 2)  # (B, L, A)


class DiffusionPolicy(BaselinePolicy):
    kind = "dp"
    config_class = DPConfig

    def __init__(self, config: DPConfig, norm_stats) -> None:
        super().__init__(config, norm_stats)
        c = config
        self.backbone = ResNetBackbone(c.backbone)
        self.keypoints = SpatialSoftmax(self.backbone.out_channels, c.keypoints)
        self.image_out = nn.Sequential(nn.Linear(2 * c.keypoints, c.image_feature_dim), nn.ReLU())
        cond_dim = c.image_feature_dim + self.embodiment.state_dim
        self.unet = TemporalUNet1d(self.embodiment.action_dim, cond_dim, c.down_dims, c.kernel_size, c.group_size,
                                   c.step_embed_dim)
        self.schedule = NoiseSchedule(c.diffusion)

    @classmethod
    def upgrade_config(cls, config: dict) -> dict:
        # checkpoints saved before `prediction` existed predicted the noise
        return config if "prediction" in config else {**config, "prediction": "epsilon"}

    def _condition(self, images: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        x = prepare_images(images, self.config.image_size, crop=self.config.crop_size, train=self.training)
        f = self.image_out(self.keypoints(self.backbone(x.to(self.device))))  # (B, image_feature_dim)
        if f.shape[0] != state.shape[0]:
            raise ValueError(f"batch sizes differ: image {f.shape[0]}, state {state.shape[0]}")
        return torch.cat([f, state], dim=-1)

    def compute_loss(self, batch: Mapping) -> tuple[torch.Tensor, dict[str, float]]:
        """x0- (or noise-) prediction MSE on the normalized chunk (padded frames excluded)."""
        a, w = self._targets(batch)
        cond = self._condition(self._images(batch), self._state(batch))
        if cond.shape[0] != a.shape[0]:
            raise ValueError(f"batch sizes differ: action {a.shape[0]}, observation {cond.shape[0]}")
        t = self.schedule.sample_timesteps(a.shape[0], device=a.device)
        eps = torch.randn_like(a)
        out = self.unet(self.schedule.add_noise(a, eps, t), t, cond)
        target = eps if self.config.prediction == "epsilon" else a
        loss = (((out - target) ** 2) * w[..., None]).sum() / (w.sum() * a.shape[-1]).clamp(min=1.0)
        return loss, {"loss": float(loss.detach()), "loss_diffusion": float(loss.detach())}

    @torch.no_grad()
    def sample_actions(self, observation: Mapping, prefix: torch.Tensor | None = None,
                       noise: torch.Tensor | None = None, steps: int | None = None) -> torch.Tensor:
        """A NORMALIZED chunk (B, H, 66) for an observation (uint8 image, NORMALIZED state), by DDIM.

        ``noise`` (B, H, 66) makes it deterministic; ``prefix`` (B, M, 66) normalized frames are
        inpainted and kept exactly; ``steps`` DDIM steps (default config.diffusion.sample_steps)."""
        B = batch_size(observation, self.config.view)
        H, A = self.config.horizon, self.embodiment.action_dim
        noise = self._check_noise(noise, B)
        if noise is None:
            noise = torch.randn(B, H, A, device=self.device)
        prefix = self._check_prefix(prefix, B)
        cond = self._condition(self._images(observation), self._state(observation))
        if cond.shape[0] != B:
            raise ValueError(f"observation batch sizes differ: {cond.shape[0]} vs {B}")
        M = 0 if prefix is None else prefix.shape[1]
        abar = self.schedule.alphas_cumprod.to(noise.device)  # float64 (T,)
        ts = self.schedule.ddim_timesteps(self.config.diffusion.sample_steps if steps is None else steps)
        clip = self.config.clip_sample
        z = noise.double().clone()
        for i, t in enumerate(ts):
            a_t = abar[t]
            if M:  # the prefix, noised to this step's level
                z[:, :M] = a_t.sqrt() * prefix.double() + (1 - a_t).sqrt() * noise[:, :M].double()
            tt = torch.full((B,), t, dtype=torch.long, device=noise.device)
            out = self.unet(z.float(), tt, cond).double()
            if self.config.prediction == "epsilon":
                eps = out
                x0 = (z - (1 - a_t).sqrt() * eps) / a_t.sqrt()
            else:
                x0 = out
                eps = (z - a_t.sqrt() * x0) / (1 - a_t).sqrt()
            if clip is not None:
                x0 = x0.clamp(-clip, clip)
                eps = (z - a_t.sqrt() * x0) / (1 - a_t).sqrt()
            a_prev = abar[ts[i + 1]] if i + 1 < len(ts) else torch.ones((), dtype=abar.dtype, device=abar.device)
            z = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
        out = z.float()
        if M:
            out[:, :M] = prefix
        return out


def _tiny() -> DPConfig:
    return DPConfig(name="tiny", image_size=32, crop_size=28,
                    backbone=ResNetConfig(widths=(8, 16), blocks=(1, 1), group_size=4), keypoints=4,
                    image_feature_dim=16, down_dims=(16, 32), kernel_size=3, group_size=4, step_embed_dim=16)


def _sim() -> DPConfig:
    # ResNet-18's layout at quarter width on 84 px crops of the 96 px frames; a U-Net 1/8 of DP's width.
    return DPConfig(name="sim", image_size=96, crop_size=84,
                    backbone=ResNetConfig(widths=(16, 32, 64, 128), blocks=(2, 2, 2, 2)), keypoints=32,
                    image_feature_dim=64, down_dims=(64, 128, 256), kernel_size=5, group_size=8, step_embed_dim=64)


def _full() -> DPConfig:
    # Diffusion Policy's published CNN sizes: ResNet-18, 32 keypoints, U-Net (512, 1024, 2048), k 5.
    return DPConfig(name="full", image_size=96, crop_size=84)


PRESETS = {"tiny": _tiny, "sim": _sim, "full": _full}


def get_dp_config(preset: str, **overrides) -> DPConfig:
    cfg = lookup(PRESETS, preset, "Diffusion Policy preset")()
    return cfg.replace(**overrides) if overrides else cfg
