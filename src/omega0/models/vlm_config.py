"""The action VLM's configuration and its named presets (omega0.models.vlm builds the model from them).

Apart from the model so that a config can be read, checked and chosen by name without importing
transformers.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from omega0.registry import lookup

_LORA_TARGETS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")


@dataclass(frozen=True)
class ActionVLMConfig:
    """The action VLM. `backbone_dir=None` builds the tiny random backbone from the fields below."""

    backbone_dir: str | None = None  # local Qwen3-VL dir; None: tiny random Qwen3-VL built offline
    image_size: int = 64  # every image is resized to image_size^2 pixels: (image_size/32)^2 image tokens
    feature_tokens: int = 8  # N readout tokens <|feat_i|>, the rows of features()
    lora_rank: int = 0  # 0: full fine-tune; > 0: LoRA on the language model + trainable new token rows
    lora_alpha: int = 32
    lora_dropout: float = 0.05
    lora_targets: tuple[str, ...] = _LORA_TARGETS
    freeze_vision: bool = False  # full fine-tune only: keep the vision tower (and its merger) frozen
    dtype: str = "float32"  # "float32" | "bfloat16"
    max_new_tokens: int | None = None  # generation cap; None: H * 66 + 1 (the most a chunk can take)
    # Tiny backbone (used only when backbone_dir is None).
    text_hidden: int = 64
    text_layers: int = 2
    text_heads: int = 4
    text_kv_heads: int = 2
    head_dim: int = 16
    text_intermediate: int = 128
    vision_hidden: int = 32
    vision_depth: int = 1
    vision_heads: int = 2
    vision_intermediate: int = 64
    patch_size: int = 16
    merge_size: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        factor = self.patch_size * self.merge_size
        if self.image_size < factor or self.image_size % factor:
            raise ValueError(f"ActionVLMConfig.image_size={self.image_size} must be a positive multiple of {factor}")
        if self.feature_tokens < 1:
            raise ValueError(f"ActionVLMConfig.feature_tokens must be >= 1, got {self.feature_tokens}")
        if self.lora_rank < 0:
            raise ValueError(f"ActionVLMConfig.lora_rank must be >= 0, got {self.lora_rank}")
        if self.dtype not in ("float32", "bfloat16"):
            raise ValueError(f"ActionVLMConfig.dtype must be 'float32' or 'bfloat16', got {self.dtype!r}")
        if self.head_dim % 2 or self.text_hidden % self.text_heads or self.text_heads % self.text_kv_heads:
            raise ValueError("ActionVLMConfig: head_dim must be even, text_heads | text_hidden, text_kv_heads | "
                             "text_heads")

    @property
    def torch_dtype(self) -> torch.dtype:
        return torch.bfloat16 if self.dtype == "bfloat16" else torch.float32


VLM_PRESETS: dict[str, ActionVLMConfig] = {
    "tiny": ActionVLMConfig(),
    # The embedded benchmark on CPU: still a random backbone, a bit wider, 96x96 images.
    "sim": ActionVLMConfig(image_size=96, feature_tokens=8, text_hidden=128, text_layers=4, head_dim=32,
                           text_intermediate=256, vision_hidden=64, vision_depth=2, vision_intermediate=128),
    # The paper: Qwen3-VL-2B-Instruct, full fine-tune (set backbone_dir, or pass the dir to from_pretrained).
    "full": ActionVLMConfig(image_size=256, feature_tokens=16, dtype="bfloat16"),
    "full_lora": ActionVLMConfig(image_size=256, feature_tokens=16, dtype="bfloat16", lora_rank=16),
}


def get_vlm_config(name: str, **overrides) -> ActionVLMConfig:
    """A preset by name ("tiny", "sim", "full", "full_lora"), with field overrides."""
    return replace(lookup(VLM_PRESETS, name, "action-VLM preset"), **overrides)
