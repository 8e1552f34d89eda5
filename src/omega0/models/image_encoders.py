"""Frozen image backbones: V-JEPA 2 for the current frame, the Wan 2.1 VAE encoder for the
future window (and, in the ``image_encoder="wan"`` ablation, for the current frame too).

Future window -> Wan causal latent frames
-----------------------------------------
Wan's causal VAE encodes T = 1 + 4n frames into 1 + n latent frames: latent 0 encodes the
first frame alone, latent j >= 1 encodes frames 4(j-1)+1 .. 4j. We encode the clip
[o_t, o_{t+1}, ..., o_{t+K}] (the current frame prepended as the causal anchor, K a
multiple of 4) and DROP latent 0, which only re-encodes the already observed o_t. The
targets are the remaining T' = K / 4 latent frames; latent j covers o_{t+4(j-1)+1 .. t+4j}
(K = 8: T' = 2, frames t+1..t+4 and t+5..t+8). Latent frame j is valid (mask True) only if
none of its 4 frames is padding past the episode end. Latents are the posterior mean,
normalized per channel with the VAE's ``latents_mean`` / ``latents_std``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from omega0.models.backbone_utils import fingerprint, freeze, images_to_float, require_files, resize, stable_config

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class VJEPAConfig:
    """V-JEPA 2 image encoder: ``path`` (local dir) for real weights, else a random-init config."""

    path: str | None = None
    hidden_size: int = 64
    num_layers: int = 2
    heads: int = 4
    patch_size: int = 16
    crop_size: int = 96  # the current frame is resized to crop_size x crop_size

    def __post_init__(self) -> None:
        if self.crop_size % self.patch_size:
            raise ValueError(f"V-JEPA crop_size {self.crop_size} is not a multiple of patch_size {self.patch_size}")


class VJEPAImageEncoder(nn.Module):
    """One current frame -> patch tokens (B, N, D), N = (crop/patch)^2, row-major grid."""

    def __init__(self, model, config: VJEPAConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone = freeze(model.encoder)  # the V-JEPA predictor is not needed
        object.__setattr__(self, "backbone_model", model)  # the whole VJEPA2Model (save_pretrained), not a submodule
        hf = model.config
        self.crop, self.patch = hf.crop_size, hf.patch_size
        self.dim = hf.hidden_size
        self.grid = (self.crop // self.patch, self.crop // self.patch)
        self.cell = 16.0 * self.patch / self.crop  # token stride in units of 1/16 of the frame
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self._meta = {"class": "VJEPA2Model.encoder", "config": stable_config(hf.to_dict())}

    @classmethod
    def build(cls, config: VJEPAConfig) -> VJEPAImageEncoder:
        from transformers import VJEPA2Config, VJEPA2Model

        if config.path is not None:
            return cls.from_pretrained(config.path, config)
        hf = VJEPA2Config(
            hidden_size=config.hidden_size, num_hidden_layers=config.num_layers,
            num_attention_heads=config.heads, patch_size=config.patch_size, crop_size=config.crop_size,
            frames_per_clip=2, tubelet_size=2, pred_hidden_size=32, pred_num_hidden_layers=1,
            pred_num_attention_heads=2, num_pooler_layers=1,
        )
        return cls(VJEPA2Model(hf), config)

    @classmethod
    def from_pretrained(cls, local_dir: str | Path, config: VJEPAConfig | None = None) -> VJEPAImageEncoder:
        from transformers import VJEPA2Model

        root = require_files(local_dir, "V-JEPA 2", ("config.json",),
                             ("model.safetensors", "model.safetensors.index.json"))
        model = VJEPA2Model.from_pretrained(str(root), local_files_only=True)
        hf = model.config
        cfg = VJEPAConfig(path=str(root), hidden_size=hf.hidden_size, num_layers=hf.num_hidden_layers,
                          heads=hf.num_attention_heads, patch_size=hf.patch_size, crop_size=hf.crop_size)
        return cls(model, cfg)

    @classmethod
    def tiny(cls) -> VJEPAImageEncoder:
        return cls.build(VJEPAConfig(hidden_size=32, num_layers=1, heads=2, patch_size=16, crop_size=32))

    def train(self, mode: bool = True):  # frozen: always eval
        return super().train(False)

    def pixels(self, images: torch.Tensor) -> torch.Tensor:
        """The backbone's input: (B, 1, 3, crop, crop) normalized, a one-frame clip."""
        x = resize(images_to_float(images.to(self.mean.device)), (self.crop, self.crop))
        x = (x - self.mean) / self.std
        return x.unsqueeze(1).to(next(self.backbone.parameters()).dtype)

    @torch.no_grad()
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.backbone(pixel_values_videos=self.pixels(images)).last_hidden_state  # (B, N, D)

    def fingerprint(self) -> str:
        return fingerprint(self.backbone, self._meta)


@dataclass(frozen=True)
class WanConfig:
    """Wan 2.1 VAE encoder: ``path`` (local dir of the ``vae`` folder) or a random-init config."""

    path: str | None = None
    base_dim: int = 8
    dim_mult: tuple[int, ...] = (1, 2, 2, 2)
    num_res_blocks: int = 1
    size: int = 96  # frames are resized to size x size before encoding (latent grid size/8)
    image_patch: int = 1  # current-frame tokens per p x p latent cells (image_encoder="wan")

    def __post_init__(self) -> None:
        if len(self.dim_mult) != 4:
            raise ValueError("WanConfig.dim_mult needs 4 entries (3 downsamplings: 8x spatial)")
        if self.size % (8 * self.image_patch):
            raise ValueError(f"Wan size {self.size} must be a multiple of 8 * image_patch")


class WanVideoEncoder(nn.Module):
    """The Wan 2.1 VAE encoder (16 channels, 4x temporal, 8x spatial), frozen; decoder dropped."""

    temporal = 4
    spatial = 8

    def __init__(self, vae, config: WanConfig) -> None:
        super().__init__()
        vae.decoder = None  # encoder only: the decoder is never used by the policy
        self.vae = freeze(vae)
        self.config = config
        self.channels = vae.config.z_dim
        self.size = config.size
        self.grid = (self.size // self.spatial, self.size // self.spatial)
        self.cell = 16.0 * self.spatial / self.size  # latent token stride in units of 1/16 of the frame
        self.register_buffer("lat_mean", torch.tensor(vae.config.latents_mean).view(1, -1, 1, 1, 1), persistent=False)
        self.register_buffer("lat_std", torch.tensor(vae.config.latents_std).view(1, -1, 1, 1, 1), persistent=False)
        self._meta = {"class": "AutoencoderKLWan.encoder", "config": stable_config(dict(vae.config)), "size": self.size}

    @classmethod
    def build(cls, config: WanConfig) -> WanVideoEncoder:
        from diffusers import AutoencoderKLWan

        if config.path is not None:
            return cls.from_pretrained(config.path, config)
        vae = AutoencoderKLWan(base_dim=config.base_dim, z_dim=16, dim_mult=list(config.dim_mult),
                               num_res_blocks=config.num_res_blocks, temperal_downsample=[False, True, True])
        return cls(vae, config)

    @classmethod
    def from_pretrained(cls, local_dir: str | Path, config: WanConfig | None = None) -> WanVideoEncoder:
        from diffusers import AutoencoderKLWan

        root = require_files(local_dir, "Wan 2.1 VAE", ("config.json",),
                             ("diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.safetensors.index.json"))
        vae = AutoencoderKLWan.from_pretrained(str(root), local_files_only=True)
        cfg = config or WanConfig()
        cfg = WanConfig(path=str(root), base_dim=vae.config.base_dim, dim_mult=tuple(vae.config.dim_mult),
                        num_res_blocks=vae.config.num_res_blocks, size=cfg.size, image_patch=cfg.image_patch)
        return cls(vae, cfg)

    @classmethod
    def tiny(cls) -> WanVideoEncoder:
        return cls.build(WanConfig(base_dim=4, dim_mult=(1, 1, 1, 1), size=32))

    def train(self, mode: bool = True):
        return super().train(False)

    @torch.no_grad()
    def encode_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 (B, T, H, W, 3) or depth (B, T, H, W) with T = 1 + 4n -> latents (B, 16, 1 + n, h, w)."""
        B, T = frames.shape[:2]
        if (T - 1) % self.temporal:
            raise ValueError(f"Wan encodes 1 + 4n frames; got {T}")
        flat = frames.reshape(B * T, *frames.shape[2:]).to(self.lat_mean.device)
        x = resize(images_to_float(flat), (self.size, self.size)) * 2 - 1  # (B*T, 3, s, s) in [-1, 1]
        x = x.view(B, T, 3, self.size, self.size).transpose(1, 2)  # (B, 3, T, s, s)
        x = x.to(next(self.vae.parameters()).dtype)
        z = self.vae.encode(x).latent_dist.mode()  # (B, 16, 1 + n, h, w)
        return (z.float() - self.lat_mean) / self.lat_std

    @torch.no_grad()
    def encode_future(self, current: torch.Tensor, future: torch.Tensor,
                      future_is_pad: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """current (B, H, W, 3), future (B, K, H, W, 3) frames t+1..t+K -> (B, 16, K/4, h, w), mask (B, K/4).

        See the module docstring for the frame -> latent mapping; mask True = valid target.
        """
        B, K = future.shape[:2]
        if K % self.temporal:
            raise ValueError(f"future_frames K={K} must be a multiple of Wan's temporal factor {self.temporal}")
        clip = torch.cat([current.unsqueeze(1), future], dim=1)  # (B, 1 + K, ...)
        z = self.encode_frames(clip)[:, :, 1:]  # (B, 16, K/4, h, w): drop the anchor's latent
        if future_is_pad is None:
            mask = torch.ones(B, K // self.temporal, dtype=torch.bool, device=z.device)
        else:
            mask = ~future_is_pad.to(z.device).bool().view(B, K // self.temporal, self.temporal).any(-1)
        return z, mask

    def fingerprint(self) -> str:
        return fingerprint(self.vae, self._meta)


class WanImageEncoder:
    """``image_encoder="wan"`` ablation: the current frame alone through the Wan encoder
    (one causal latent frame) -> tokens (B, N, 16 p^2) on the (h/p, w/p) grid.

    A plain wrapper (not an nn.Module) around a shared WanVideoEncoder so that the weights are
    registered once.
    """

    def __init__(self, wan: WanVideoEncoder) -> None:
        self.wan = wan
        p = wan.config.image_patch
        self.patch = p
        self.grid = (wan.grid[0] // p, wan.grid[1] // p)
        self.dim = wan.channels * p * p
        self.cell = 16.0 * wan.spatial * p / wan.size

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        z = self.wan.encode_frames(images.unsqueeze(1))[:, :, 0]  # (B, C, h, w)
        B, C, h, w = z.shape
        p = self.patch
        z = z.view(B, C, h // p, p, w // p, p).permute(0, 2, 4, 1, 3, 5)  # (B, h/p, w/p, C, p, p)
        return z.reshape(B, (h // p) * (w // p), C * p * p)  # (B, N, C p^2)

    def fingerprint(self) -> str:
        return self.wan.fingerprint() + f"-img{self.patch}"
