"""The VLM prefix adapter: action-aware VLM features f_vlm for (view, image, instruction).

Any module with ``features(view, images, instructions) -> (B, N, D)`` is accepted:
``view`` (B,) long (0 ego, 1 exo, 2 exo_depth), ``images`` uint8 (B, H, W, 3) (depth: uint16
(B, H, W)), ``instructions`` list[str]. The Stage-1 action VLM (omega0.models.vlm.ActionVLM)
is loaded with ``source="action_vlm"`` from a local directory.

``source="standin"`` builds StandInVLM, a small frozen random-init transformer with the same
interface and output shape. It is a SIMPLIFICATION used by the ``tiny`` and ``sim`` presets
when no Stage-1 checkpoint is available: its features carry no action semantics.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from omega0.models.backbone_utils import fingerprint, freeze, images_to_float, resize
from omega0.models.layers import CrossBlock, SelfBlock
from omega0.registry import unknown_name

SOURCES = ("standin", "action_vlm", "external")


@dataclass(frozen=True)
class VLMPrefixConfig:
    source: str = "standin"  # "standin" | "action_vlm" (path) | "external" (module passed to the policy)
    path: str | None = None
    dim: int = 64  # feature width D of the VLM features (standin: its width)
    tokens: int = 8  # N, the fixed number of prefix tokens
    standin_layers: int = 1
    standin_image: int = 32  # the stand-in sees a size x size image in 8 x 8 patches

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise unknown_name("VLM source", self.source, SOURCES, ValueError)
        if self.source == "action_vlm" and not self.path:
            raise ValueError("VLMPrefixConfig(source='action_vlm') needs path= (a Stage-1 checkpoint directory)")
        if self.standin_image % 8:
            raise ValueError("standin_image must be a multiple of 8")


class StandInVLM(nn.Module):
    """Frozen random-init stand-in: image patches + instruction bytes + view -> N query tokens."""

    def __init__(self, config: VLMPrefixConfig) -> None:
        super().__init__()
        D = config.dim
        self.config = config
        self.patch = nn.Linear(3 * 64, D)
        self.byte_emb = nn.Embedding(257, D)
        self.view_emb = nn.Embedding(3, D)
        self.queries = nn.Parameter(torch.randn(config.tokens, D) * 0.02)
        heads = max(1, D // 32)
        self.enc = nn.ModuleList(SelfBlock(D, heads) for _ in range(config.standin_layers))
        self.read = CrossBlock(D, heads)
        freeze(self)

    def train(self, mode: bool = True):
        return super().train(False)

    @torch.no_grad()
    def features(self, view: torch.Tensor, images: torch.Tensor, instructions: list[str]) -> torch.Tensor:
        dev = self.queries.device
        s = self.config.standin_image
        x = resize(images_to_float(images.to(dev)), (s, s))  # (B, 3, s, s)
        B = x.shape[0]
        x = x.view(B, 3, s // 8, 8, s // 8, 8).permute(0, 2, 4, 1, 3, 5).reshape(B, (s // 8) ** 2, 192)  # (B, P, 3*8*8)
        text = [list(t.encode("utf-8")[:32]) or [256] for t in instructions]
        L = max(len(t) for t in text)
        ids = torch.full((B, L), 256, dtype=torch.long, device=dev)
        for i, t in enumerate(text):
            ids[i, : len(t)] = torch.tensor(t, device=dev)
        tok = torch.cat([self.view_emb(view.to(dev).long())[:, None], self.patch(x), self.byte_emb(ids)], 1)
        for blk in self.enc:
            tok = blk(tok)
        return self.read(self.queries.expand(B, -1, -1), tok)  # (B, N, D)


def check_vlm_interface(module) -> None:
    fn = getattr(module, "features", None)
    if fn is None or not callable(fn):
        raise TypeError(f"VLM prefix module {type(module).__name__} has no features(view, images, instructions)")
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return
    if len([p for p in params.values() if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]) < 3 and not any(
        p.kind == p.VAR_POSITIONAL for p in params.values()
    ):
        raise TypeError(f"{type(module).__name__}.features must take (view, images, instructions)")


class VLMPrefix(nn.Module):
    """Wraps the VLM module; frozen. Call it as ``vlm(view, images, instructions) -> (B, N, D)``."""

    def __init__(self, module: nn.Module, config: VLMPrefixConfig) -> None:
        super().__init__()
        check_vlm_interface(module)
        self.module = freeze(module) if isinstance(module, nn.Module) else module
        self.config = config
        self.dim = int(getattr(module, "feature_dim", config.dim))
        self.tokens = int(getattr(module, "num_prefix_tokens", config.tokens))

    @classmethod
    def build(cls, config: VLMPrefixConfig, module: nn.Module | None = None) -> VLMPrefix:
        if module is not None:
            return cls(module, config)
        if config.source == "standin":
            return cls(StandInVLM(config), config)
        if config.source == "action_vlm":
            return cls.from_pretrained(config.path, config)
        raise ValueError("VLM source 'external' needs the module: Omega0Policy(config, norm_stats, vlm=module)")

    @classmethod
    def from_pretrained(cls, local_dir: str | Path, config: VLMPrefixConfig | None = None) -> VLMPrefix:
        from omega0.models import vlm as vlm_mod  # lazy: the Stage-1 action VLM, imported when a prefix loads one

        if not Path(local_dir).is_dir():
            raise FileNotFoundError(f"action VLM: checkpoint directory {str(local_dir)!r} does not exist")
        module = vlm_mod.ActionVLM.from_pretrained(local_dir)
        return cls(module, config or VLMPrefixConfig(source="action_vlm", path=str(local_dir)))

    @classmethod
    def tiny(cls) -> VLMPrefix:
        return cls.build(VLMPrefixConfig(dim=32, tokens=4, standin_image=16))

    def train(self, mode: bool = True):
        return super().train(False)

    @torch.no_grad()
    def forward(self, view: torch.Tensor, images: torch.Tensor, instructions: list[str]) -> torch.Tensor:
        out = self.module.features(view, images, list(instructions))
        if out.dim() != 3 or out.shape[0] != len(instructions):
            raise ValueError(f"VLM features must be (B, N, D) with B={len(instructions)}; got {tuple(out.shape)}")
        return out.float()

    @property
    def is_saved_with_policy(self) -> bool:
        """Random-init stand-in weights travel in the policy checkpoint; a Stage-1 VLM is referenced."""
        return isinstance(self.module, StandInVLM)

    def fingerprint(self) -> str:
        meta = {"class": type(self.module).__name__, "config": self.config.__dict__}
        fp = getattr(self.module, "fingerprint", None)
        if callable(fp):
            return fingerprint(None, {**meta, "module": fp()})
        return fingerprint(self.module if isinstance(self.module, nn.Module) else None, meta)
