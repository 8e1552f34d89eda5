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

Streamed targets (``encode_episode``, the cache's default ``wan_mode="stream"``)
--------------------------------------------------------------------------------
The per-row window above encodes every frame ~9 times (once in each window it falls in).
The encoder is a stack of causal convolutions, so it can instead run once over a whole
episode. Its temporal downsamplings are stride-2 convolutions; run at stride 1 ("a trous":
the later layers see the phases stacked in the batch, each an ordinary causal stream), they
give a latent at EVERY frame f, covering o_{f-3..f}, in the chunk grid whose boundaries fall
just after f - 4, f - 8, ... Row t then takes the latents at frames t+4 and t+8: exactly the
frames o_{t+1..t+4}, o_{t+5..t+8} of the per-row targets (same alignment, same masks), but

    per-row:   causal context starts at o_t            [o_t][o_t+1..t+4][o_t+5..t+8]
    streamed:  full-rate layers see o_0 .. o_{t+8};    ...[o_t-3..t][o_t+1..t+4][o_t+5..t+8]
               the half-rate layers start at frame t mod 2, the quarter-rate ones at t mod 4

so a streamed target also depends on up to ``stream_context()`` frames before o_t. Row 0
of an episode is the per-row target exactly (the stream starts at o_0 like the window);
other rows differ by a relative L2 that ``benchmarks/cache.py`` measures. Every layer runs
once per frame (the half- and quarter-rate ones at full rate), ~7x fewer operations than
the per-row windows. Targets past the episode end are masked exactly as in the per-row
path, and hold zeros (the per-row path encodes the clamped, repeated last frame there).
"""

from __future__ import annotations

import contextlib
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
        from transformers import VJEPA2Config, VJEPA2Model  # lazy: transformers is slow to import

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
        from transformers import VJEPA2Model  # lazy: transformers is slow to import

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
        from diffusers import AutoencoderKLWan  # lazy: diffusers is slow to import

        if config.path is not None:
            return cls.from_pretrained(config.path, config)
        vae = AutoencoderKLWan(base_dim=config.base_dim, z_dim=16, dim_mult=list(config.dim_mult),
                               num_res_blocks=config.num_res_blocks, temperal_downsample=[False, True, True])
        return cls(vae, config)

    @classmethod
    def from_pretrained(cls, local_dir: str | Path, config: WanConfig | None = None) -> WanVideoEncoder:
        from diffusers import AutoencoderKLWan  # lazy: diffusers is slow to import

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

    def _pixels(self, flat: torch.Tensor) -> torch.Tensor:
        """uint8 (N, H, W, 3) or depth (N, H, W) -> (N, 3, s, s) in [-1, 1], the VAE's dtype."""
        x = resize(images_to_float(flat.to(self.lat_mean.device)), (self.size, self.size)) * 2 - 1
        return x.to(next(self.vae.parameters()).dtype)

    @torch.no_grad()
    def encode_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 (B, T, H, W, 3) or depth (B, T, H, W) with T = 1 + 4n -> latents (B, 16, 1 + n, h, w)."""
        B, T = frames.shape[:2]
        if (T - 1) % self.temporal:
            raise ValueError(f"Wan encodes 1 + 4n frames; got {T}")
        x = self._pixels(frames.reshape(B * T, *frames.shape[2:]))  # (B*T, 3, s, s)
        x = x.view(B, T, 3, self.size, self.size).transpose(1, 2)  # (B, 3, T, s, s)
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

    # ------------------------------------------------------------------ streamed (one pass per episode)
    def stream_context(self) -> int:
        """Frames before f that the streamed latent at frame f can depend on (its causal receptive
        field, a multiple of 4): the sum over the causal convolutions of (kernel - 1) x the
        frame stride of their layer."""
        # lazy: diffusers is slow to import
        from diffusers.models.autoencoders.autoencoder_kl_wan import WanCausalConv3d, WanResample

        reach, stride = 0, 1
        for m in self.vae.encoder.modules():
            if isinstance(m, WanResample) and m.mode == "downsample3d":
                reach += (m.time_conv.kernel_size[0] - 1) * stride
                stride *= 2
            elif isinstance(m, WanCausalConv3d) and not any(m is r.time_conv for r in self._downsamples()):
                reach += (m.kernel_size[0] - 1) * stride
        return -(-reach // self.temporal) * self.temporal

    def _downsamples(self):
        from diffusers.models.autoencoders.autoencoder_kl_wan import WanResample  # lazy: diffusers is slow to import

        return [m for m in self.vae.encoder.down_blocks if isinstance(m, WanResample) and m.mode == "downsample3d"]

    def _stream(self, x: torch.Tensor) -> torch.Tensor:
        """Pixels (1, 3, T, s, s), T a multiple of 4 -> normalized latents (16, T, h, w), one per frame.

        diffusers' modules called without a feature cache run as whole-sequence causal streams
        (equal to its chunk-by-chunk ``_encode``) but skip the temporal downsampling; here each
        downsampling is a stride-1 causal conv whose outputs are split by phase into the batch.
        """
        vae = self.vae
        if getattr(vae.config, "patch_size", None) is not None or getattr(vae.config, "is_residual", False):
            raise ValueError("streamed Wan encoding supports the Wan 2.1 VAE only (no patchify, no residual blocks)")
        # Channels-last 3-D convolutions are ~2x faster on CPU (oneDNN), except the 3-channel input
        # one (a slow fallback there); the per-row path is left as it was.
        x = _input_conv(vae.encoder.conv_in, x).contiguous(memory_format=torch.channels_last_3d)
        with _channels_last_3d(vae, skip=vae.encoder.conv_in):
            return self._stream_layers(x)

    def _stream_layers(self, x: torch.Tensor) -> torch.Tensor:
        """After conv_in: the down blocks, the mid block and the head, one latent per frame."""
        vae, enc = self.vae, self.vae.encoder
        downsamples = self._downsamples()
        for layer in enc.down_blocks:
            x = _residual(layer, x) if hasattr(layer, "conv_shortcut") else layer(x)  # downsample3d: spatial only
            if any(layer is d for d in downsamples):
                tc = layer.time_conv  # (3, 1, 1) kernel, stride 2, no padding
                c = torch.nn.functional.conv3d(x, tc.weight, tc.bias)  # (B, C, T - 2, h, w): frames 2..T-1
                x = torch.cat([x[:, :, :2], c], 2)  # each phase's stream starts with its first element alone
                B, C, T, h, w = x.shape
                x = x.view(B, C, T // 2, 2, h, w).permute(0, 3, 1, 2, 4, 5)  # (B, 2, C, T/2, h, w)
                x = x.reshape(B * 2, C, T // 2, h, w)  # phases into the batch: b' = 2 b + phase
        mid = enc.mid_block
        x = _residual(mid.resnets[0], x)
        for attn, res in zip(mid.attentions, mid.resnets[1:], strict=False):
            x = _residual(res, attn(x))
        x = _causal_conv(enc.conv_out, torch.nn.functional.silu(_rms_norm(enc.norm_out, x), inplace=True))
        z = vae.quant_conv(x)[:, : self.channels]  # the posterior mean (B', 16, T/4, h, w)
        n = len(downsamples)
        P, T4 = 2 ** n, z.shape[2]
        # batch b' = 2^(n-1) p1 + ... + p_n (p_i: the parity at the i-th downsampling); the frame is
        # 4 m + r with r = p1 + 2 p2 + ... : reverse the bits
        bits = z.view(*([2] * n), *z.shape[1:])  # (2[p1], ..., 2[p_n], 16, T/P, h, w)
        z = bits.permute(*range(n - 1, -1, -1), *range(n, n + 4)).reshape(P, *z.shape[1:])  # (r, 16, T/P, h, w)
        z = z.permute(1, 2, 0, 3, 4).reshape(self.channels, T4 * P, *z.shape[3:])  # (16, T, h, w): frame 4m + r
        return (z.float() - self.lat_mean[0]) / self.lat_std[0]

    @torch.no_grad()
    def encode_stream(self, frames: torch.Tensor, window: int | None = None) -> torch.Tensor:
        """One episode, uint8 (T, H, W, 3) or depth (T, H, W) -> latents (16, T, h, w).

        Latent f covers o_{f-3..f} (see the module docstring). Long episodes go in windows of
        `window` frames, each preceded by ``stream_context()`` frames that are encoded and
        dropped, so the result does not depend on the window.
        """
        T = frames.shape[0]
        ctx = self.stream_context()
        if window is None:  # keep one full-resolution activation near 256 MiB
            per_frame = 4 * self.vae.config.base_dim * self.size * self.size
            window = max(2 * ctx, (2 ** 28 // per_frame) // self.temporal * self.temporal)
        window = max(self.temporal, window // self.temporal * self.temporal)
        out = []
        for w0 in range(0, T, window):
            a, b = max(0, w0 - ctx), min(T, w0 + window)
            clip = frames[a:b]
            pad = -(b - a) % self.temporal
            if pad:  # the stream needs whole 4-frame groups; these trailing latents are dropped
                clip = torch.cat([clip, clip[-1:].expand(pad, *clip.shape[1:])])
            x = self._pixels(clip).transpose(0, 1).unsqueeze(0)  # (1, 3, T_w, s, s)
            out.append(self._stream(x)[:, w0 - a: b - a])
        return torch.cat(out, 1)

    @torch.no_grad()
    def encode_episode(self, frames: torch.Tensor, future_frames: int,
                       window: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One episode's frames (T, H, W, 3) -> every row's streamed targets (T, 16, K/4, h, w), mask (T, K/4).

        Row t's target j (0-based) is the streamed latent at frame t + 4 (j + 1); a target
        touching a frame past the end is masked, as in ``encode_future``, and zero (the per-row
        path encodes the repeated last frame there; no frame past the end is encoded here).
        """
        K, T = int(future_frames), frames.shape[0]
        if K % self.temporal or K <= 0:
            raise ValueError(f"future_frames K={K} must be a positive multiple of Wan's temporal factor "
                             f"{self.temporal}")
        z = self.encode_stream(frames, window)  # (16, T, h, w)
        ends = torch.arange(T, device=z.device)[:, None] + self.temporal * torch.arange(1, K // self.temporal + 1,
                                                                                        device=z.device)
        mask = ends < T  # (T, K/4): none of o_{t+4j+1 .. t+4j+4} is past the end
        targets = z[:, ends.clamp(max=T - 1)].permute(1, 0, 2, 3, 4)  # (16, T, K/4, h, w) -> (T, 16, K/4, h, w)
        return targets.masked_fill(~mask[:, None, :, None, None], 0.0).contiguous(), mask

    def fingerprint(self) -> str:
        return fingerprint(self.vae, self._meta)


@contextlib.contextmanager
def _channels_last_3d(module: nn.Module, skip: nn.Module | None = None):
    """The module's 5-D (conv3d) weights, but those of `skip`, in channels-last memory order while
    inside (values unchanged)."""
    skipped = {id(p) for p in skip.parameters()} if skip is not None else set()
    saved = [(p, p.data) for p in module.parameters() if p.dim() == 5 and id(p) not in skipped]
    try:
        for p, data in saved:
            p.data = data.contiguous(memory_format=torch.channels_last_3d)
        yield
    finally:
        for p, data in saved:
            p.data = data


def _rms_norm(norm, x: torch.Tensor) -> torch.Tensor:
    """diffusers' WanRMS_norm (channel-first, float32) as x / max(|x|_2, 1e-12) over channels,
    with the norm as a plain sum of squares: ~3x faster on CPU than ``F.normalize`` over dim 1."""
    inv = torch.rsqrt(x.square().sum(1, keepdim=True).clamp_min_(1e-24))  # (B, 1, T, h, w)
    out = (x * inv).mul_(norm.scale * norm.gamma)
    return out.add_(norm.bias) if torch.is_tensor(norm.bias) else out


def _causal_conv(conv, x: torch.Tensor) -> torch.Tensor:
    """diffusers' WanCausalConv3d without a cache, for kernel-3 convs over >= 8 channels: padded in
    time on both sides by the conv itself and the first T outputs kept (the causal ones), which
    saves the padded copy; other convs (the 3-channel input one is slow so) go through the module."""
    kt, T = conv.kernel_size[0], x.shape[2]
    if kt == 1 or conv.in_channels < 8:
        return conv(x)
    pad = (kt - 1, conv._padding[2], conv._padding[0])  # (time, h, w)
    return torch.nn.functional.conv3d(x, conv.weight, conv.bias, 1, pad)[:, :, :T]


def _input_conv(conv, x: torch.Tensor) -> torch.Tensor:
    """The 3-channel input WanCausalConv3d over (1, C, T, H, W), T even, as two half-length clips in a
    batch of 2 (each with its 2 frames of causal context): the same outputs, but PyTorch then picks
    oneDNN, where a single short clip falls back to its ~4x slower reference 3-D convolution."""
    kt, T = conv.kernel_size[0], x.shape[2]
    if x.shape[0] != 1 or T % 2 or T < 2 * kt:
        return conv(x)
    pad = conv._padding  # (w, w, h, h, time before, time after)
    xp = torch.nn.functional.pad(x, pad)  # (1, C, T + kt - 1, H + 2, W + 2)
    half = T // 2
    pair = torch.cat([xp[:, :, : half + kt - 1], xp[:, :, half:]], 0)  # (2, C, T/2 + kt - 1, ...)
    y = torch.nn.functional.conv3d(pair, conv.weight, conv.bias)  # (2, C', T/2, H, W)
    return torch.cat([y[:1], y[1:]], 2)


def _residual(block, x: torch.Tensor) -> torch.Tensor:
    """diffusers' WanResidualBlock.forward without a feature cache (eval: no dropout), leaner on memory."""
    h = x if isinstance(block.conv_shortcut, torch.nn.Identity) else block.conv_shortcut(x)
    y = torch.nn.functional.silu(_rms_norm(block.norm1, x), inplace=True)
    y = torch.nn.functional.silu(_rms_norm(block.norm2, _causal_conv(block.conv1, y)), inplace=True)
    return _causal_conv(block.conv2, y) + h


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
