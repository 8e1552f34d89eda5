"""The frozen encoders of the policy, reachable as ``policy.encoders``.

    enc = policy.encoders
    enc.image(images)                      uint8 (B,H,W,3) | depth (B,H,W) -> (B, N, D_img)
    enc.text(instructions)                 list[str] -> (B, L, D_txt), mask (B, L) bool
    enc.future(current, future, is_pad)    (B,H,W,3), (B,K,H,W,3), (B,K) -> (B,16,K/4,h,w), mask (B,K/4)
    enc.vlm(view, images, instructions)    (B,) long, images, list[str] -> (B, N_vlm, D_vlm)
    enc.fingerprints()                     {name: hash of config and weights}

Everything here is frozen (requires_grad False, always in eval mode). Weights of random-init
encoders travel in the policy checkpoint; encoders loaded from a local directory are
referenced by path and checked by fingerprint on load.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from omega0.models.image_encoders import VJEPAConfig, VJEPAImageEncoder, WanConfig, WanImageEncoder, WanVideoEncoder
from omega0.models.prefix_adapter import VLMPrefix, VLMPrefixConfig
from omega0.models.text_encoder import T5Config, T5TextEncoder


@dataclass(frozen=True)
class EncodersConfig:
    vjepa: VJEPAConfig = field(default_factory=VJEPAConfig)
    t5: T5Config = field(default_factory=T5Config)
    wan: WanConfig = field(default_factory=WanConfig)
    vlm: VLMPrefixConfig = field(default_factory=VLMPrefixConfig)


class FrozenEncoders(nn.Module):
    def __init__(self, config: EncodersConfig, *, image_encoder: str, use_vlm_prefix: bool,
                 use_video_queries: bool, vlm: nn.Module | None = None) -> None:
        super().__init__()
        self.config = config
        self.image_encoder = image_encoder
        self.text_encoder = T5TextEncoder.build(config.t5)
        need_wan = use_video_queries or image_encoder == "wan"
        self.wan = WanVideoEncoder.build(config.wan) if need_wan else None
        self.vjepa = VJEPAImageEncoder.build(config.vjepa) if image_encoder == "vjepa" else None
        # not registered as a submodule: the weights are registered once, under vjepa / wan
        object.__setattr__(self, "_image", self.vjepa if self.vjepa is not None else WanImageEncoder(self.wan))
        self.vlm_prefix = VLMPrefix.build(config.vlm, vlm) if use_vlm_prefix else None
        self._use_video = use_video_queries

    def train(self, mode: bool = True):  # frozen: always eval
        return super().train(False)

    # ---- shapes the predictor is built for
    @property
    def image_dim(self) -> int:
        return self._image.dim

    @property
    def image_grid(self) -> tuple[int, int]:
        return self._image.grid

    @property
    def image_cell(self) -> float:
        return self._image.cell

    @property
    def text_dim(self) -> int:
        return self.text_encoder.dim

    @property
    def vlm_dim(self) -> int:
        return 0 if self.vlm_prefix is None else self.vlm_prefix.dim

    # ---- the encoders
    @torch.no_grad()
    def image(self, images: torch.Tensor) -> torch.Tensor:
        return self._image(images).float()

    @torch.no_grad()
    def text(self, instructions: list[str] | str) -> tuple[torch.Tensor, torch.Tensor]:
        return self.text_encoder(instructions)

    @torch.no_grad()
    def future(self, current: torch.Tensor, future: torch.Tensor,
               future_is_pad: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        if self.wan is None:
            raise RuntimeError("this policy has no Wan encoder (use_video_queries=False and image_encoder='vjepa')")
        return self.wan.encode_future(current, future, future_is_pad)

    @torch.no_grad()
    def vlm(self, view: torch.Tensor, images: torch.Tensor, instructions: list[str]) -> torch.Tensor:
        if self.vlm_prefix is None:
            raise RuntimeError("this policy has no VLM prefix (use_vlm_prefix=False)")
        return self.vlm_prefix(view, images, instructions)

    def fingerprints(self) -> dict[str, str]:
        out = {"text": self.text_encoder.fingerprint(), "image": self._image.fingerprint()}
        if self.wan is not None and self._use_video:
            out["future"] = self.wan.fingerprint()
        if self.vlm_prefix is not None:
            out["vlm"] = self.vlm_prefix.fingerprint()
        return out

    def referenced_prefixes(self) -> list[str]:
        """State-dict prefixes (under 'encoders.') NOT saved with the policy: loaded from a local dir."""
        out = []
        if self.config.t5.path:
            out.append("text_encoder.")
        if self.wan is not None and self.config.wan.path:
            out.append("wan.")
        if self.vjepa is not None and self.config.vjepa.path:
            out.append("vjepa.")
        if self.vlm_prefix is not None and not self.vlm_prefix.is_saved_with_policy:
            out.append("vlm_prefix.")
        return out
