"""The joint video-action latent predictor (paper §Stage 2).

    prefix p = [f_vlm, f_text, view token r^v, f_img]       (projected to the width)
    q_m: H motion queries (1-D RoPE over t)        q_v: T' x h x w video queries (3-D RoPE)

    p~   = SelfAttn_p^{Lp}(p)      (2-D RoPE on image tokens; none on VLM/text/view)
    q~m  = SelfAttn_m^{Lq}(q_m)    q~v = SelfAttn_v^{Lq}(q_v)
    q-m  = CrossAttn_m^{Lc}(q~m, p~)   q-v = CrossAttn_v^{Lc}(q~v, p~)
    h_m  = CrossAttn_mv^{Lmv}(q-m, q-v)                     h_v = q-v
    y^_v = head(h_v)  ->  (B, 16, T', h, w) predicted Wan latents

With ``use_video_queries=False`` the video queries, their stacks, the head and the
motion->video attention do not exist; h_m = q-m.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from omega0.models.layers import CrossBlock, SelfBlock
from omega0.models.rope import AxialRoPE, grid_positions, time_positions

VIEW_INDEX = {"ego": 0, "exo": 1, "exo_depth": 2}


@dataclass(frozen=True)
class PredictorConfig:
    width: int = 128
    heads: int = 4
    prefix_depth: int = 1  # self-attention layers over the prefix
    query_depth: int = 1  # self-attention layers over each query set
    cross_depth: int = 1  # motion->prefix and video->prefix cross-attention layers
    motion_video_depth: int = 1  # motion->video cross-attention layers
    mlp_ratio: float = 4.0
    video_patch: int = 1  # video queries per p x p Wan latent cells (1 = one query per latent token)
    rope_theta: float = 100.0
    # A learned absolute position per image token, added to its projection. 2-D RoPE makes
    # attention *weights* depend on where a token is, but values carry no position, so "where
    # is the apple" would reach the motion queries only indirectly; this puts it in the values.
    image_abs_pos: bool = True

    def __post_init__(self) -> None:
        if self.width % self.heads:
            raise ValueError(f"predictor width {self.width} is not divisible by {self.heads} heads")
        for name in ("prefix_depth", "query_depth", "cross_depth", "motion_video_depth"):
            if getattr(self, name) < 0:
                raise ValueError(f"PredictorConfig.{name} must be >= 0")
        if self.cross_depth < 1:
            raise ValueError("PredictorConfig.cross_depth must be >= 1 (queries must see the prefix)")
        if self.video_patch < 1:
            raise ValueError("PredictorConfig.video_patch must be >= 1")


@dataclass(frozen=True)
class PredictorShapes:
    """Token layout the predictor is built for (derived from the encoders)."""

    horizon: int
    img_dim: int
    img_grid: tuple[int, int]
    img_cell: float  # image token stride, units of 1/16 frame
    text_dim: int
    vlm_dim: int  # 0 = no VLM prefix
    latent_channels: int
    latent_grid: tuple[int, int, int]  # (T', h, w); T' = 0 = no video queries
    latent_cell: float  # latent token stride, units of 1/16 frame
    latent_t_stride: float = 4.0  # control steps per latent frame (Wan: 4x temporal)
    latent_t_offset: float = 1.5  # centre of latent frame 0 in control steps (frames t+1..t+4)


class JointPredictor(nn.Module):
    # Run the input-independent query self-attention once per batch (see forward); a plain
    # attribute, not config: it changes no weight and no result beyond float rounding.
    shared_queries: bool = True

    def __init__(self, config: PredictorConfig, shapes: PredictorShapes) -> None:
        super().__init__()
        W, c = config.width, config
        self.config, self.shapes = config, shapes
        self.rope = AxialRoPE(W // c.heads, theta=c.rope_theta)
        self.img_proj = nn.Linear(shapes.img_dim, W)
        self.text_proj = nn.Linear(shapes.text_dim, W)
        self.vlm_proj = nn.Linear(shapes.vlm_dim, W) if shapes.vlm_dim else None
        self.view_emb = nn.Embedding(len(VIEW_INDEX), W)  # learnable view tokens: ego, exo, exo_depth
        self.segment = nn.Parameter(torch.randn(4, W) * 0.02)  # vlm, text, view, image
        gh, gw = shapes.img_grid
        self.register_buffer("img_pos", grid_positions(1, gh, gw, cell=shapes.img_cell), persistent=False)
        self.img_abs_pos = nn.Parameter(torch.randn(gh * gw, W) * 0.02) if c.image_abs_pos else None
        self.prefix_blocks = nn.ModuleList(SelfBlock(W, c.heads, self.rope, c.mlp_ratio) for _ in range(c.prefix_depth))
        self.prefix_norm = nn.LayerNorm(W)

        H = shapes.horizon
        self.motion_queries = nn.Parameter(torch.randn(H, W) * 0.02)
        self.register_buffer("motion_pos", time_positions(H), persistent=False)
        self.motion_self = nn.ModuleList(SelfBlock(W, c.heads, self.rope, c.mlp_ratio) for _ in range(c.query_depth))
        self.motion_cross = nn.ModuleList(CrossBlock(W, c.heads, self.rope, c.mlp_ratio) for _ in range(c.cross_depth))

        T, h, w = shapes.latent_grid
        self.use_video = T > 0
        if self.use_video:
            p = c.video_patch
            if h % p or w % p:
                raise ValueError(f"Wan latent grid {h}x{w} is not divisible by video_patch {p}")
            self.vgrid = (T, h // p, w // p)
            nv = T * (h // p) * (w // p)
            self.video_queries = nn.Parameter(torch.randn(nv, W) * 0.02)
            self.register_buffer(
                "video_pos", grid_positions(
                    T, h // p, w // p, t_offset=shapes.latent_t_offset, t_scale=shapes.latent_t_stride,
                    cell=shapes.latent_cell * p,
                ), persistent=False
            )
            self.video_self = nn.ModuleList(SelfBlock(W, c.heads, self.rope, c.mlp_ratio) for _ in range(c.query_depth))
            self.video_cross = nn.ModuleList(CrossBlock(W, c.heads, self.rope, c.mlp_ratio)
                                             for _ in range(c.cross_depth))
            self.motion_video = nn.ModuleList(
                CrossBlock(W, c.heads, self.rope, c.mlp_ratio) for _ in range(c.motion_video_depth)
            )
            self.video_norm = nn.LayerNorm(W)
            self.video_head = nn.Linear(W, shapes.latent_channels * p * p)
        self.motion_norm = nn.LayerNorm(W)

    def build_prefix(self, f_img, f_text, text_mask, view, f_vlm=None):
        """Prefix tokens (B, Np, W), positions (Np, 3) and key mask (B, Np)."""
        B = f_img.shape[0]
        dev = f_img.device
        tokens, masks = [], []
        n_free = 0  # tokens without RoPE (VLM, text, view): position 0 = identity rotation
        if self.vlm_proj is not None:
            if f_vlm is None:
                raise ValueError("the predictor was built with a VLM prefix but got no 'features.vlm'")
            tokens.append(self.vlm_proj(f_vlm) + self.segment[0])
            masks.append(torch.ones(B, f_vlm.shape[1], dtype=torch.bool, device=dev))
            n_free += f_vlm.shape[1]
        tokens.append(self.text_proj(f_text) + self.segment[1])
        masks.append(text_mask.to(dev).bool())
        tokens.append(self.view_emb(view.to(dev).long()).unsqueeze(1) + self.segment[2])  # (B, 1, W)
        masks.append(torch.ones(B, 1, dtype=torch.bool, device=dev))
        n_free += f_text.shape[1] + 1
        if f_img.shape[1] != self.img_pos.shape[0]:
            raise ValueError(f"'features.image' has {f_img.shape[1]} tokens; this predictor expects "
                             f"{self.img_pos.shape[0]}")
        img = self.img_proj(f_img) + self.segment[3]  # (B, N_img, W)
        tokens.append(img if self.img_abs_pos is None else img + self.img_abs_pos)
        masks.append(torch.ones(B, f_img.shape[1], dtype=torch.bool, device=dev))
        pos = torch.cat([self.img_pos.new_zeros(n_free, 3), self.img_pos], 0)  # (Np, 3)
        return torch.cat(tokens, 1), pos, torch.cat(masks, 1)

    def forward(self, f_img, f_text, text_mask, view, f_vlm=None,
                return_video: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Returns h_m (B, H, W) and predicted future latents (B, C, T', h, w) or None.

        ``return_video=False`` skips only the latent head (inference: h_v is still computed
        because the motion queries attend to it)."""
        p, p_pos, p_mask = self.build_prefix(f_img, f_text, text_mask, view, f_vlm)
        p_pos = self.rope.angles(p_pos)  # RoPE angles computed once per forward
        m_pos = self.rope.angles(self.motion_pos)
        for blk in self.prefix_blocks:
            p = blk(p, p_pos, p_mask)
        p = self.prefix_norm(p)
        B = p.shape[0]
        # The query stacks' self-attention sees only the learned queries, never the input: with
        # shared_queries it runs once (batch 1) and its output is broadcast to the batch (the
        # same values; the gradient sums over the batch either way). Off: the reference path,
        # every example computes it.
        nq = 1 if self.shared_queries else B
        qm = self.motion_queries.unsqueeze(0).expand(nq, -1, -1)  # (1|B, H, W)
        for blk in self.motion_self:
            qm = blk(qm, m_pos)
        qm = qm.expand(B, -1, -1)  # (B, H, W)
        for blk in self.motion_cross:
            qm = blk(qm, p, m_pos, p_pos, p_mask)
        if not self.use_video:
            return self.motion_norm(qm), None
        qv = self.video_queries.unsqueeze(0).expand(nq, -1, -1)  # (1|B, Nv, W)
        v_pos = self.rope.angles(self.video_pos)
        for blk in self.video_self:
            qv = blk(qv, v_pos)
        qv = qv.expand(B, -1, -1)  # (B, Nv, W)
        for blk in self.video_cross:
            qv = blk(qv, p, v_pos, p_pos, p_mask)
        for blk in self.motion_video:
            qm = blk(qm, qv, m_pos, v_pos)
        if not return_video:
            return self.motion_norm(qm), None
        return self.motion_norm(qm), self.unpatchify(self.video_head(self.video_norm(qv)))

    def unpatchify(self, y: torch.Tensor) -> torch.Tensor:
        T, gh, gw = self.vgrid
        p, C = self.config.video_patch, self.shapes.latent_channels
        B = y.shape[0]
        y = y.view(B, T, gh, gw, C, p, p)  # (B, T', gh, gw, C, p, p)
        return y.permute(0, 4, 1, 2, 5, 3, 6).reshape(B, C, T, gh * p, gw * p)  # (B, C, T', h, w)
