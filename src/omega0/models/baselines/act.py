"""ACT (Zhao et al. 2023): a CVAE transformer that predicts action chunks from a camera image
and the robot state, adapted as the paper does to the humanoid action (64 latent + 2 hand
commands) and ω-0's chunk length H.

    training   CVAE encoder([CLS], state, a_t..a_t+H-1) -> mu, logvar;  z = mu + sigma * eps
    both       ResNet(image) -> g x g tokens; encoder([z], state, image tokens) -> memory
               decoder(H learned queries, memory) -> a_t..a_t+H-1   (normalized actions)
    loss       L1 on the (non-padded) chunk + kl_weight * KL(q(z | a, s) || N(0, I))
    inference  z = 0: one forward pass, deterministic (``noise`` and ``steps`` are ignored)

Timing contract, as run by the receding-horizon executor (H = 25, execute K):

    step          t     t+1 ...  t+K-1 | t+K ...                t+H-1
    observed      o_t, s_t (the instruction is not an input: ACT has no language input)
    predicted     a_t ..................................................... a_t+H-1
    executed      a_t ... a_t+K-1      (then a new chunk from o_t+K)

The executor's RTC prefix is not an input either (ACT is not trained on one); the executor
keeps it exactly, whatever the chunk holds. Temporal ensembling (ACT's option): with
``temporal_ensemble = m > 0`` every returned chunk is, per future step, the average of all
chunks predicted for that step, weighted w_i = exp(-m i) from the oldest (i = 0) on; the
policy assumes ``ensemble_stride`` control steps between calls (ACT: query every step, so
run it with ``--execute 1`` and stride 1). ``reset()`` clears the history.

SIMPLIFICATION: no ImageNet-pretrained ResNet-18 here (see common.py): the image encoder is
trained from scratch, with GroupNorm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
from torch import nn

from omega0.models.baselines.common import (
    BaselineIOConfig,
    BaselinePolicy,
    ResNetBackbone,
    ResNetConfig,
    batch_size,
    check_io_fields,
    prepare_images,
)
from omega0.registry import lookup


@dataclass(frozen=True)
class ACTConfig(BaselineIOConfig):
    backbone: ResNetConfig = field(default_factory=ResNetConfig)
    dim: int = 512
    heads: int = 8
    ff: int = 3200
    encoder_layers: int = 4  # transformer encoder over (z, state, image tokens)
    decoder_layers: int = 7  # transformer decoder of the H action queries
    vae_layers: int = 4  # the CVAE's encoder over (CLS, state, actions)
    latent_dim: int = 32
    kl_weight: float = 10.0
    dropout: float = 0.1
    temporal_ensemble: float = 0.0  # m of w_i = exp(-m i); 0 = off
    ensemble_stride: int = 1  # control steps between sample_actions calls (the executor's K)

    def __post_init__(self) -> None:
        errors = check_io_fields(self)
        for name in ("dim", "heads", "ff", "encoder_layers", "decoder_layers", "vae_layers", "latent_dim",
                     "ensemble_stride"):
            if getattr(self, name) < 1:
                errors.append(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.heads >= 1 and self.dim % self.heads:
            errors.append(f"dim {self.dim} must be divisible by heads {self.heads}")
        if self.kl_weight < 0 or self.temporal_ensemble < 0 or not 0 <= self.dropout < 1:
            errors.append("kl_weight and temporal_ensemble must be >= 0 and dropout in [0, 1)")
        if self.image_size >= 16 and self.backbone.grid(self.image_size) < 1:
            errors.append(f"image_size {self.image_size} is too small for the backbone")
        if errors:
            raise ValueError("invalid ACTConfig: " + "; ".join(errors))



def _stack(kind: str, dim: int, heads: int, ff: int, layers: int, dropout: float) -> nn.Module:
    if kind == "encoder":
        layer = nn.TransformerEncoderLayer(dim, heads, ff, dropout, batch_first=True, norm_first=True)
        return nn.TransformerEncoder(layer, layers, norm=nn.LayerNorm(dim), enable_nested_tensor=False)
    layer = nn.TransformerDecoderLayer(dim, heads, ff, dropout, batch_first=True, norm_first=True)
    return nn.TransformerDecoder(layer, layers, norm=nn.LayerNorm(dim))


class ACTPolicy(BaselinePolicy):
    kind = "act"
    config_class = ACTConfig

    def __init__(self, config: ACTConfig, norm_stats) -> None:
        super().__init__(config, norm_stats)
        c = config
        S, A, D = self.embodiment.state_dim, self.embodiment.action_dim, c.dim
        self.backbone = ResNetBackbone(c.backbone)
        self.image_proj = nn.Conv2d(self.backbone.out_channels, D, 1)
        self.grid = c.backbone.grid(c.image_size)
        # CVAE encoder (training only)
        self.vae_cls = nn.Parameter(torch.zeros(1, 1, D))
        self.vae_state = nn.Linear(S, D)
        self.vae_action = nn.Linear(A, D)
        self.vae_pos = nn.Parameter(torch.randn(1, 2 + c.horizon, D) * 0.02)
        self.vae_encoder = _stack("encoder", D, c.heads, c.ff, c.vae_layers, c.dropout)
        self.to_latent = nn.Linear(D, 2 * c.latent_dim)
        # observation encoder and action decoder
        self.latent_in = nn.Linear(c.latent_dim, D)
        self.state_in = nn.Linear(S, D)
        self.obs_pos = nn.Parameter(torch.randn(1, 2 + self.grid * self.grid, D) * 0.02)
        self.encoder = _stack("encoder", D, c.heads, c.ff, c.encoder_layers, c.dropout)
        self.queries = nn.Parameter(torch.randn(1, c.horizon, D) * 0.02)
        self.decoder = _stack("decoder", D, c.heads, c.ff, c.decoder_layers, c.dropout)
        self.head = nn.Linear(D, A)
        self._history: list[tuple[int, torch.Tensor]] = []  # temporal ensembling: (start step, chunk)
        self._calls = 0

    # ------------------------------------------------------------------ network
    def _image_tokens(self, images: torch.Tensor) -> torch.Tensor:
        x = prepare_images(images, self.config.image_size).to(self.device)  # (B, 3, S, S)
        f = self.image_proj(self.backbone(x))  # (B, D, g, g)
        return f.flatten(2).transpose(1, 2)  # (B, g*g, D)

    def _decode(self, z: torch.Tensor, state: torch.Tensor, img: torch.Tensor) -> torch.Tensor:
        tokens = torch.cat([self.latent_in(z)[:, None], self.state_in(state)[:, None], img], dim=1)  # (B, 2+g*g, D)
        memory = self.encoder(tokens + self.obs_pos)
        q = self.queries.expand(z.shape[0], -1, -1)  # (B, H, D)
        return self.head(self.decoder(q, memory))  # (B, H, A)

    def _posterior(self, actions: torch.Tensor, state: torch.Tensor, weight: torch.Tensor):
        B = actions.shape[0]
        tokens = torch.cat([self.vae_cls.expand(B, -1, -1), self.vae_state(state)[:, None],
                            self.vae_action(actions)], dim=1)  # (B, 2+H, D)
        pad = torch.cat([torch.zeros(B, 2, dtype=torch.bool, device=actions.device), weight == 0], dim=1)
        h = self.vae_encoder(tokens + self.vae_pos, src_key_padding_mask=pad)[:, 0]  # (B, D)
        mu, logvar = self.to_latent(h).chunk(2, dim=-1)  # (B, Z) each
        return mu, logvar

    # ------------------------------------------------------------------ the interface
    def compute_loss(self, batch: Mapping) -> tuple[torch.Tensor, dict[str, float]]:
        """L1 on the normalized chunk (padded frames excluded) + kl_weight * KL; the batch holds
        the normalized state and action (as OmegaDataset gives them with norm_stats)."""
        a, w = self._targets(batch)
        state = self._state(batch)
        img = self._image_tokens(self._images(batch))
        if not (a.shape[0] == state.shape[0] == img.shape[0]):
            raise ValueError(f"batch sizes differ: action {a.shape[0]}, state {state.shape[0]}, image {img.shape[0]}")
        mu, logvar = self._posterior(a, state, w)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        pred = self._decode(z, state, img)
        l1 = ((pred - a).abs() * w[..., None]).sum() / (w.sum() * a.shape[-1]).clamp(min=1.0)
        kl = (-0.5 * (1 + logvar - mu**2 - logvar.exp())).sum(-1).mean()
        loss = l1 + self.config.kl_weight * kl
        return loss, {"loss": float(loss.detach()), "loss_l1": float(l1.detach()), "loss_kl": float(kl.detach())}

    @torch.no_grad()
    def sample_actions(self, observation: Mapping, prefix: torch.Tensor | None = None,
                       noise: torch.Tensor | None = None, steps: int | None = None) -> torch.Tensor:
        """A NORMALIZED chunk (B, H, 66) for an observation (uint8 image, NORMALIZED state).

        Deterministic: z = 0. ``noise`` and ``prefix`` are checked for shape only and
        ``steps`` is ignored (see the module docstring)."""
        B = batch_size(observation, self.config.view)
        self._check_noise(noise, B)
        self._check_prefix(prefix, B)
        state = self._state(observation)
        img = self._image_tokens(self._images(observation))
        if not state.shape[0] == img.shape[0] == B:
            raise ValueError(f"observation batch sizes differ: state {state.shape[0]}, image {img.shape[0]}")
        z = torch.zeros(B, self.config.latent_dim, device=self.device)
        chunk = self._decode(z, state, img)
        if self.config.temporal_ensemble > 0:
            chunk = self._ensemble(chunk)
        return chunk

    def _ensemble(self, chunk: torch.Tensor) -> torch.Tensor:
        H, m = self.config.horizon, self.config.temporal_ensemble
        if self._history and self._history[0][1].shape != chunk.shape:
            self.reset()
        now = self._calls * self.config.ensemble_stride
        self._calls += 1
        self._history = [(s, c) for s, c in self._history if s + H > now] + [(now, chunk)]
        out = torch.zeros_like(chunk)
        wsum = chunk.new_zeros(H)
        for i, (s, c) in enumerate(self._history):  # oldest first
            off = now - s
            w = math.exp(-m * i)
            out[:, : H - off] += w * c[:, off:]
            wsum[: H - off] += w
        return out / wsum[None, :, None]

    def reset(self) -> None:
        self._history, self._calls = [], 0


def _tiny() -> ACTConfig:
    return ACTConfig(name="tiny", image_size=32, backbone=ResNetConfig(widths=(8, 16), blocks=(1, 1), group_size=4),
                     dim=32, heads=2, ff=64, encoder_layers=1, decoder_layers=1, vae_layers=1, latent_dim=8,
                     dropout=0.0)


def _sim() -> ACTConfig:
    # ResNet-18's layout at quarter width (a 2-core CPU trains it at batch 32) on the benchmark's
    # 96 px ego frames: a 3 x 3 grid of image tokens.
    return ACTConfig(name="sim", image_size=96, backbone=ResNetConfig(widths=(16, 32, 64, 128), blocks=(2, 2, 2, 2)),
                     dim=128, heads=4, ff=512, encoder_layers=2, decoder_layers=2, vae_layers=2, latent_dim=32)


def _full() -> ACTConfig:
    # ACT's published sizes: ResNet-18, 512 wide, 4 encoder / 7 decoder layers, 3200 ff, z 32, beta 10.
    return ACTConfig(name="full", image_size=224)


PRESETS = {"tiny": _tiny, "sim": _sim, "full": _full}


def get_act_config(preset: str, **overrides) -> ACTConfig:
    cfg = lookup(PRESETS, preset, "ACT preset")()
    return cfg.replace(**overrides) if overrides else cfg
