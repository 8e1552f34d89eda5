"""Parameter counts per component and FLOPs per policy update, built on the meta device.

``summarize(preset)`` builds the policy with ``torch.device("meta")`` (no weights are
allocated or downloaded) and runs one policy update — encoders once, predictor and
condition fusion once, the DiT once per DDIM step — under ``FlopCounterMode``.

The Qwen3-VL-2B action VLM of the ``full`` preset is not built (it is the Stage-1 model):
its parameters come from a meta-device Qwen3-VL of the published 2B shape, and its FLOPs are
the analytic 2 x parameters x tokens estimate (vision tower over the image patches, language
model over the merged image tokens plus the instruction), which ignores the attention
score terms (a few percent at these lengths).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from omega0.data.keys import IMAGE_EGO, STATE, TASK
from omega0.embodiment import get_embodiment
from omega0.models.config import Omega0Config, get_config
from omega0.models.policy import Omega0Policy

H100_BF16_DENSE_TFLOPS = 989.0
PAPER_FORWARD_S = 0.14  # paper App. B.1: one forward pass ~0.14 s (> 7 Hz)
EXAMPLE_INSTRUCTION = "pick up the apple from the table and place it into the basket"


@dataclass
class Summary:
    preset: str
    params: dict[str, int] = field(default_factory=dict)  # component -> parameters
    trainable: int = 0
    gflops: dict[str, float] = field(default_factory=dict)  # component -> GFLOP per update
    steps: int = 10
    notes: list[str] = field(default_factory=list)

    @property
    def total_gflops(self) -> float:
        return sum(self.gflops.values())

    def format(self) -> str:
        lines = [f"omega0 model preset {self.preset!r}", "", f"{'component':<28}{'parameters':>16}"]
        for k, v in self.params.items():
            lines.append(f"{k:<28}{v:>16,}")
        lines.append(f"{'trainable (predictor..DiT)':<28}{self.trainable:>16,}")
        lines += ["", f"FLOPs per policy update ({self.steps} DDIM steps)", f"{'part':<28}{'GFLOP':>16}"]
        for k, v in self.gflops.items():
            lines.append(f"{k:<28}{v:>16.2f}")
        lines.append(f"{'total':<28}{self.total_gflops:>16.2f}")
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


class ShapeOnlyVLM(nn.Module):
    """Meta-device placeholder for the external Stage-1 VLM: right output shape, no compute."""

    def __init__(self, dim: int, tokens: int) -> None:
        super().__init__()
        self.feature_dim, self.num_prefix_tokens = dim, tokens
        self.anchor = nn.Parameter(torch.zeros(0))

    def features(self, view, images, instructions):
        return torch.zeros(len(instructions), self.num_prefix_tokens, self.feature_dim, device=self.anchor.device)


class _MetaNormStats:
    """Identity normalization for the meta-device build (the summary needs shapes only)."""

    def __init__(self, embodiment: str) -> None:
        self.embodiment = embodiment

    def normalize_state(self, x):
        return x

    def normalize_action(self, x):
        return x


def qwen3vl_2b_estimate(image_size: int, text_tokens: int) -> tuple[int, float]:
    """(parameters, GFLOP) of Qwen3-VL-2B on one image + instruction, analytic 2·P·N."""
    from transformers import Qwen3VLConfig, Qwen3VLForConditionalGeneration  # lazy: transformers is slow to import

    cfg = Qwen3VLConfig(
        text_config=dict(hidden_size=2048, intermediate_size=6144, num_hidden_layers=28, num_attention_heads=16,
                         num_key_value_heads=8, head_dim=128, vocab_size=151936, tie_word_embeddings=True),
        vision_config=dict(depth=24, hidden_size=1024, intermediate_size=4096, num_heads=16, patch_size=16,
                           spatial_merge_size=2, out_hidden_size=2048, deepstack_visual_indexes=[5, 11, 17]),
        tie_word_embeddings=True,
    )
    with torch.device("meta"):
        model = Qwen3VLForConditionalGeneration(cfg)
    vis = sum(p.numel() for n, p in model.named_parameters() if ".visual." in f".{n}")
    emb = cfg.text_config.vocab_size * cfg.text_config.hidden_size
    total = sum(p.numel() for p in model.parameters())
    text_nonemb = total - vis - emb
    patches = (image_size // 16) ** 2
    llm_tokens = patches // 4 + text_tokens
    return total, (2 * vis * patches + 2 * text_nonemb * llm_tokens) / 1e9


def _count(module: nn.Module | None) -> int:
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def summarize(preset: str | Omega0Config, steps: int | None = None) -> Summary:
    config = get_config(preset) if isinstance(preset, str) else preset
    steps = steps or config.diffusion.sample_steps
    emb = get_embodiment(config.embodiment)
    vlm = None
    notes = []
    with torch.device("meta"):
        if config.use_vlm_prefix and config.encoders.vlm.source == "external":
            vlm = ShapeOnlyVLM(config.encoders.vlm.dim, config.encoders.vlm.tokens)
        policy = Omega0Policy(config, _MetaNormStats(config.embodiment), vlm=vlm)
    enc = policy.encoders
    s = Summary(preset=config.name, steps=steps)
    s.params = {
        "text encoder (T5)": _count(enc.text_encoder),
        "image encoder (" + config.image_encoder + ")": _count(enc.vjepa) if enc.vjepa is not None else 0,
        "Wan VAE encoder": _count(enc.wan),
        "VLM prefix": _count(enc.vlm_prefix),
        "joint predictor": _count(policy.predictor),
        "state encoder": _count(policy.state_encoder),
        "condition fusion": _count(policy.fusion),
        "action DiT": _count(policy.dit),
    }
    s.trainable = sum(s.params[k] for k in ("joint predictor", "state encoder", "condition fusion", "action DiT"))
    size = config.encoders.vjepa.crop_size if config.image_encoder == "vjepa" else config.encoders.wan.size
    img = torch.zeros(1, size, size, 3, dtype=torch.uint8, device="meta")
    obs = {IMAGE_EGO: img, STATE: torch.zeros(1, emb.state_dim), TASK: [EXAMPLE_INSTRUCTION]}

    def flops(fn) -> tuple[float, object]:
        fc = FlopCounterMode(display=False)
        with fc:
            out = fn()
        return fc.get_total_flops() / 1e9, out

    g_txt, _ = flops(lambda: enc.text([EXAMPLE_INSTRUCTION]))
    g_img, f_img = flops(lambda: enc.image(img))
    view = torch.zeros(1, dtype=torch.long, device="meta")
    g_vlm = 0.0
    if enc.vlm_prefix is not None:
        g_vlm, _ = flops(lambda: enc.vlm(view, img, [EXAMPLE_INSTRUCTION]))
        if vlm is not None:
            p_vlm, g_vlm = qwen3vl_2b_estimate(config.encoders.vjepa.crop_size, text_tokens=48)
            s.params["VLM prefix"] = p_vlm
            notes.append("VLM prefix: Qwen3-VL-2B, parameters from a meta-device build, FLOPs = 2·P·N estimate")
    feats = policy.encode_observation(obs)
    g_pred, (cond, cmask, pooled, _) = flops(lambda: policy.condition(feats, torch.zeros(1, emb.state_dim,
                                                                                          device="meta"), video=False))
    H, A = config.horizon, emb.action_dim
    z = torch.zeros(1, H, A, device="meta")
    t = torch.zeros(1, dtype=torch.long, device="meta")
    clean = torch.zeros(1, H, dtype=torch.bool, device="meta")
    g_dit, _ = flops(lambda: policy.dit(z, t, clean, cond, cmask, pooled))
    s.gflops = {"image encoder": g_img, "VLM prefix": g_vlm, "predictor + fusion": g_pred,
                f"DiT x {steps}": g_dit * steps}
    notes.append(f"T5 text features are computed once per instruction ({g_txt:.2f} GFLOP), not per update")
    s.notes = notes
    return s


def implied_h100_seconds(gflops: float, utilization: float = 0.4) -> float:
    return gflops * 1e9 / (utilization * H100_BF16_DENSE_TFLOPS * 1e12)


__all__ = ["Summary", "summarize", "implied_h100_seconds", "PAPER_FORWARD_S", "np"]
