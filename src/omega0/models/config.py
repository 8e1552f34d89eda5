"""Omega0Config: everything needed to rebuild the policy, with named presets.

    get_config("tiny")   tests: the full architecture at toy sizes, builds in well under 2 s
    get_config("sim")    the embedded MuJoCo benchmark on a 2-core CPU; frozen encoders are
                         small configs of the real classes (SIMPLIFICATION: no pretrained
                         weights can be downloaded here; the V-JEPA encoder is pretrained on the
                         benchmark's images by `omega0 train vision`), and no VLM prefix
    get_config("full")   the paper's backbones: Qwen3-VL-2B action VLM (external module or
                         checkpoint), V-JEPA 2 ViT-L/16 at 256 px, T5-v1.1-base, Wan 2.1 VAE at
                         256 px; predictor width 1024 (4 + 4 + 4 + 2 layers) and a 12-block,
                         1024-wide DiT. The paper does not state these widths/depths; they are
                         our choice (0.63 B trainable parameters: predictor 0.28 B, DiT 0.32 B).

Top-level fields are the ablation switches and the ones the trainer overrides
(``model.use_rtc=false`` etc.); nested sizes live in the per-module configs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field

from omega0.data.keys import DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, VIEW_KEYS
from omega0.embodiment import EMBODIMENTS
from omega0.models.diffusion import DiffusionConfig
from omega0.models.dit import ActionDiTConfig
from omega0.models.encoders import EncodersConfig
from omega0.models.image_encoders import VJEPAConfig, WanConfig
from omega0.models.predictor import PredictorConfig
from omega0.models.prefix_adapter import VLMPrefixConfig
from omega0.models.text_encoder import T5Config
from omega0.overrides import from_dict
from omega0.registry import lookup

VIEW_MODES = ("ego", "omni")
IMAGE_ENCODERS = ("vjepa", "wan")

# ω-0_Omni: exocentric observations for the locomotion-heavy tasks (paper §Main Experiment).
# Matched against the task name or, as a case-insensitive substring, the instruction.
OMNI_TASK_VIEWS: tuple[tuple[str, str], ...] = (
    ("put_clothes_into_bucket", IMAGE_EXO),
    ("washing_machine", IMAGE_EXO),
    ("mop_floor", IMAGE_EXO),
    ("pick_garbage", IMAGE_EXO),
    ("put_apple_and_close_drawer", IMAGE_EXO),
    ("clothes from bed", IMAGE_EXO),
    ("towel", IMAGE_EXO),
    ("mop", IMAGE_EXO),
    ("different heights", IMAGE_EXO),
    ("drawer", IMAGE_EXO),
    ("cloth from the bed", IMAGE_EXO),  # the household's put_clothes_into_bucket instruction
    ("trash bin", IMAGE_EXO),  # the household's pick_garbage instruction
)


@dataclass(frozen=True)
class Omega0Config:
    name: str = "custom"
    embodiment: str = "g1_dex3"
    horizon: int = 25  # H: actions per chunk = motion queries
    future_frames: int = 8  # K: future frames o[t+1:t+K] -> K/4 Wan latent frames
    # Ablation switches (paper Table "ablation").
    use_state: bool = True
    use_vlm_prefix: bool = True
    use_video_queries: bool = True
    use_rtc: bool = True
    image_encoder: str = "vjepa"  # "vjepa" | "wan"
    # Views: "ego" always uses the ego camera; "omni" picks the view per task via task_views.
    view_mode: str = "ego"
    task_views: tuple[tuple[str, str], ...] = OMNI_TASK_VIEWS
    default_view: str = IMAGE_EGO
    # Objective.
    lambda_video: float = 1.0  # λ_video (not given in the paper)
    rtc_max_prefix: int = 8  # M ~ U{0..8}
    mask_action_pad: bool = True  # no loss on action frames past the episode end
    # Modules.
    encoders: EncodersConfig = field(default_factory=EncodersConfig)
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    dit: ActionDiTConfig = field(default_factory=ActionDiTConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)

    def __post_init__(self) -> None:
        errors = []
        if self.embodiment not in EMBODIMENTS:
            errors.append(f"unknown embodiment {self.embodiment!r}; known: {sorted(EMBODIMENTS)}")
        if self.horizon < 2:
            errors.append(f"horizon must be >= 2, got {self.horizon}")
        if self.use_video_queries and (self.future_frames < 4 or self.future_frames % 4):
            errors.append("future_frames must be a positive multiple of 4 (Wan's temporal factor), got "
                          f"{self.future_frames}")
        if self.image_encoder not in IMAGE_ENCODERS:
            errors.append(f"image_encoder must be one of {IMAGE_ENCODERS}, got {self.image_encoder!r}")
        if self.view_mode not in VIEW_MODES:
            errors.append(f"view_mode must be one of {VIEW_MODES}, got {self.view_mode!r}")
        for key in [self.default_view] + [v for _, v in self.task_views]:
            if key not in VIEW_KEYS:
                errors.append(f"view {key!r} is not a view key; known: {list(VIEW_KEYS)}")
        if not 0 <= self.rtc_max_prefix < self.horizon:
            errors.append(f"rtc_max_prefix must be in [0, horizon), got {self.rtc_max_prefix}")
        if self.lambda_video < 0:
            errors.append(f"lambda_video must be >= 0, got {self.lambda_video}")
        if errors:
            raise ValueError("invalid Omega0Config: " + "; ".join(errors))

    @property
    def latent_frames(self) -> int:
        return self.future_frames // 4 if self.use_video_queries else 0

    def view_for_task(self, task: str) -> str:
        """The view key used for a task (name or instruction) under this config's view mode."""
        if self.view_mode == "ego":
            return IMAGE_EGO
        low = task.lower()
        for pattern, key in self.task_views:
            if low == pattern.lower() or pattern.lower().replace("_", " ") in low or pattern.lower() in low:
                return key
        return self.default_view

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> Omega0Config:
        return from_dict(cls, data, "Omega0Config")

    def replace(self, **overrides) -> Omega0Config:
        """dataclasses.replace that also accepts dotted nested keys ('dit.depth': 2)."""
        flat, nested = split_dotted(overrides)
        for head, kw in nested.items():
            sub = getattr(self, head)
            if head == "encoders":
                inner: dict[str, dict] = {}
                for k, v in kw.items():
                    a, b = k.split(".", 1)
                    inner.setdefault(a, {})[b] = v
                flat[head] = dataclasses.replace(sub, **{a: dataclasses.replace(getattr(sub, a), **b)
                                                         for a, b in inner.items()})
            else:
                flat[head] = dataclasses.replace(sub, **kw)
        return dataclasses.replace(self, **flat)


def split_dotted(overrides: Mapping[str, object]) -> tuple[dict, dict[str, dict]]:
    """{'a': 1, 'dit.depth': 2} -> ({'a': 1}, {'dit': {'depth': 2}}): plain keys, and dotted keys by head."""
    flat = {k: v for k, v in overrides.items() if "." not in k}
    nested: dict[str, dict] = {}
    for k, v in overrides.items():
        if "." in k:
            head, rest = k.split(".", 1)
            nested.setdefault(head, {})[rest] = v
    return flat, nested


def _tiny() -> Omega0Config:
    return Omega0Config(
        name="tiny",
        encoders=EncodersConfig(
            vjepa=VJEPAConfig(hidden_size=32, num_layers=1, heads=2, patch_size=16, crop_size=32),
            t5=T5Config(d_model=32, d_ff=64, num_layers=1, num_heads=2, d_kv=16, max_length=24),
            wan=WanConfig(base_dim=4, dim_mult=(1, 1, 1, 1), num_res_blocks=1, size=32),
            vlm=VLMPrefixConfig(dim=32, tokens=4, standin_image=16),
        ),
        predictor=PredictorConfig(width=32, heads=2, prefix_depth=1, query_depth=1, cross_depth=1,
                                  motion_video_depth=1, mlp_ratio=2.0),
        dit=ActionDiTConfig(width=32, depth=2, heads=2, mlp_ratio=2.0, fusion_depth=1, state_hidden=64),
    )


def _sim() -> Omega0Config:
    # No VLM prefix: with no pretrained VLM here, the prefix would be the frozen random stand-in,
    # whose features vary by 6 % across frames (a constant the policy cannot use). A Stage-1
    # action VLM trained on the benchmark can still be plugged in (vlm_checkpoint=DIR,
    # model.use_vlm_prefix=true).
    return Omega0Config(
        name="sim",
        use_vlm_prefix=False,
        encoders=EncodersConfig(
            vjepa=VJEPAConfig(hidden_size=96, num_layers=2, heads=4, patch_size=16, crop_size=96),
            t5=T5Config(d_model=64, d_ff=128, num_layers=2, num_heads=4, d_kv=16, max_length=32),
            wan=WanConfig(base_dim=8, dim_mult=(1, 2, 2, 2), num_res_blocks=1, size=96, image_patch=2),
            vlm=VLMPrefixConfig(dim=64, tokens=8, standin_image=32),
        ),
        predictor=PredictorConfig(width=128, heads=4, prefix_depth=1, query_depth=1, cross_depth=1,
                                  motion_video_depth=1, mlp_ratio=2.0, video_patch=2),
        dit=ActionDiTConfig(width=128, depth=3, heads=4, mlp_ratio=2.0, fusion_depth=1, state_hidden=128),
    )


def _full() -> Omega0Config:
    return Omega0Config(
        name="full",
        encoders=EncodersConfig(
            # V-JEPA 2 ViT-L/16 (facebook/vjepa2-vitl-fpc64-256): 1024 wide, 24 layers, 16 heads.
            vjepa=VJEPAConfig(hidden_size=1024, num_layers=24, heads=16, patch_size=16, crop_size=256),
            # T5-v1.1-base encoder (768 wide, 12 layers); the paper names only "a pretrained T5".
            t5=T5Config(d_model=768, d_ff=2048, num_layers=12, num_heads=12, d_kv=64, max_length=64, vocab_size=32128),
            # Wan 2.1 VAE (Wan-AI/Wan2.1-*-Diffusers, vae/): base_dim 96, dim_mult (1,2,4,4).
            wan=WanConfig(base_dim=96, dim_mult=(1, 2, 4, 4), num_res_blocks=2, size=256, image_patch=2),
            # Qwen3-VL-2B action VLM (Stage 1): hidden 2048, a fixed 64-token prefix.
            vlm=VLMPrefixConfig(source="external", dim=2048, tokens=64),
        ),
        predictor=PredictorConfig(width=1024, heads=16, prefix_depth=4, query_depth=4, cross_depth=4,
                                  motion_video_depth=2, mlp_ratio=4.0, video_patch=2),
        dit=ActionDiTConfig(width=1024, depth=12, heads=16, mlp_ratio=4.0, fusion_depth=2, state_hidden=1024),
    )


PRESETS = {"tiny": _tiny, "sim": _sim, "full": _full}


def get_config(preset: str, **overrides) -> Omega0Config:
    """A named preset, optionally with (dotted) field overrides; unknown names suggest the closest."""
    cfg = lookup(PRESETS, preset, "model preset")()
    return cfg.replace(**overrides) if overrides else cfg


__all__ = ["Omega0Config", "get_config", "PRESETS", "VIEW_MODES", "IMAGE_ENCODERS", "DEPTH_EXO"]
