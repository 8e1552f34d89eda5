"""The action DiT: state encoder, condition fusion, and adaLN-Zero blocks over z_tau (H x 66).

The network predicts x0 from (z_tau, tau, clean-frame flags, fused condition); it knows
nothing about the noise schedule (see omega0.models.diffusion).

    c_dit  = Phi_cond([h_m, f_text, f_state])            once per sampled chunk
    c      = t_emb(tau) + pool(c_dit)                    adaLN-Zero modulation
    x      = in(z_tau) + clean_flag_emb                  per-frame "this frame is clean" (RTC)
    x     += pos_emb                                     learned positions over the horizon
    x     += frame(c_dit[:, :H])                         frame-aligned condition (frame_condition)
    block: x += g1 * SelfAttn(mod(LN(x)))
           x += g2 * CrossAttn(mod(LN(x)), c_dit)
           x += g3 * MLP(mod(LN(x)))                    (shift, scale, gate) from c, zero-init
    x0_hat = Linear(mod(LN(x)))                          zero-init: x0_hat = 0 at init
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from omega0.models.layers import Attention, SelfBlock, mlp
from omega0.models.rope import AxialRoPE, no_positions, time_positions


@dataclass(frozen=True)
class ActionDiTConfig:
    width: int = 128
    depth: int = 4
    heads: int = 4
    mlp_ratio: float = 4.0
    fusion_depth: int = 1  # self-attention layers of the condition fusion
    state_hidden: int = 256
    # Add the fused motion query of frame j to the DiT token of frame j (motion queries are
    # matched 1:1 to the chunk's frames). Without this direct path the DiT learns the
    # observation-dependent part of x0 only through cross-attention from noisy tokens and
    # the pooled adaLN vector, which plateaus at the mean for ~850 high-noise steps on one
    # episode (measurements: the learning notes in the README).
    frame_condition: bool = True

    def __post_init__(self) -> None:
        if self.width % self.heads:
            raise ValueError(f"DiT width {self.width} is not divisible by {self.heads} heads")
        if self.depth < 1 or self.fusion_depth < 0:
            raise ValueError("DiT depth must be >= 1 and fusion_depth >= 0")


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal embedding (B, dim) of integer diffusion steps t (B,)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([args.cos(), args.sin()], dim=-1)
    return torch.nn.functional.pad(emb, (0, dim % 2))


class StateEncoder(nn.Module):
    """MLP on the normalized robot state -> one condition token."""

    def __init__(self, state_dim: int, width: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(state_dim, hidden), nn.SiLU(), nn.Linear(hidden, width))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.net(state).unsqueeze(1)  # (B, 1, W)


class ConditionFusion(nn.Module):
    """Phi_cond: project [h_m, f_text, f_state] to the DiT width, add segment embeddings,
    mix with self-attention. Returns tokens (B, Nc, W), their mask (B, Nc) and a pooled (B, W)."""

    def __init__(self, motion_dim: int, text_dim: int, width: int, heads: int, depth: int, horizon: int,
                 use_state: bool, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.motion_proj = nn.Linear(motion_dim, width)
        self.text_proj = nn.Linear(text_dim, width)
        self.segment = nn.Parameter(torch.zeros(3, width))  # motion, text, state
        nn.init.normal_(self.segment, std=0.02)
        self.use_state = use_state
        self.horizon = horizon
        self.rope = AxialRoPE(width // heads)
        self.blocks = nn.ModuleList(SelfBlock(width, heads, self.rope, mlp_ratio) for _ in range(depth))
        self.norm = nn.LayerNorm(width)

    def forward(self, h_m: torch.Tensor, f_text: torch.Tensor, text_mask: torch.Tensor,
                f_state: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        B, L = f_text.shape[:2]
        parts = [self.motion_proj(h_m) + self.segment[0], self.text_proj(f_text) + self.segment[1]]
        masks = [torch.ones(B, h_m.shape[1], dtype=torch.bool, device=h_m.device), text_mask]
        dev = h_m.device
        pos = [time_positions(h_m.shape[1]).to(dev), no_positions(L).to(dev)]
        if self.use_state:
            if f_state is None:
                raise ValueError("condition fusion was built with use_state=True but got no state feature")
            parts.append(f_state + self.segment[2])
            masks.append(torch.ones(B, 1, dtype=torch.bool, device=h_m.device))
            pos.append(no_positions(1).to(dev))
        x = torch.cat(parts, dim=1)  # (B, Nc, W)
        mask = torch.cat(masks, dim=1)  # (B, Nc)
        p = self.rope.angles(torch.cat(pos, dim=0))  # from (Nc, 3) positions
        for blk in self.blocks:
            x = blk(x, p, mask)
        x = self.norm(x)
        w = mask.to(x.dtype)[..., None]
        pooled = (x * w).sum(1) / w.sum(1).clamp(min=1.0)  # (B, W)
        return x, mask, pooled


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return torch.addcmul(shift[:, None], x, 1 + scale[:, None])  # x * (1 + scale) + shift


class DiTBlock(nn.Module):
    """adaLN-Zero block: self-attention over the chunk, cross-attention to the condition, MLP."""

    def __init__(self, width: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(width, heads)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.cross = Attention(width, heads)
        self.norm3 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.mlp = mlp(width, mlp_ratio)
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 9 * width))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x, c, cond, cond_mask, cond_kv=None, mod=None):
        """``mod``: this block's nine modulation vectors for ``c`` when precomputed (sampling)."""
        s1, sc1, g1, s2, sc2, g2, s3, sc3, g3 = mod if mod is not None else self.ada(c).chunk(9, dim=-1)  # 9 x (B, W)
        x = torch.addcmul(x, g1[:, None], self.attn(modulate(self.norm1(x), s1, sc1)))
        x = torch.addcmul(x, g2[:, None], self.cross(modulate(self.norm2(x), s2, sc2), cond, ctx_mask=cond_mask,
                                                     kv=cond_kv))
        return torch.addcmul(x, g3[:, None], self.mlp(modulate(self.norm3(x), s3, sc3)))


class ActionDiT(nn.Module):
    """x0_hat = D(z_tau, tau, clean | c_dit); z_tau (B, H, A)."""

    def __init__(self, config: ActionDiTConfig, action_dim: int, horizon: int) -> None:
        super().__init__()
        W = config.width
        self.config, self.horizon, self.action_dim = config, horizon, action_dim
        self.inp = nn.Linear(action_dim, W)
        self.clean_emb = nn.Embedding(2, W)  # 0 = noisy frame, 1 = clean RTC prefix frame
        self.t_mlp = nn.Sequential(nn.Linear(W, W), nn.SiLU(), nn.Linear(W, W))
        self.pool_proj = nn.Linear(W, W)
        # Learned absolute positions over the horizon, added once (cheaper per denoising step than RoPE
        # in every block; the chunk always has exactly H frames).
        self.pos_emb = nn.Parameter(torch.randn(horizon, W) * 0.02)
        self.frame_proj = nn.Linear(W, W) if config.frame_condition else None
        self.blocks = nn.ModuleList(DiTBlock(W, config.heads, config.mlp_ratio) for _ in range(config.depth))
        self.final_norm = nn.LayerNorm(W, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(W, 2 * W))
        self.out = nn.Linear(W, action_dim)
        for lin in (self.final_ada[1], self.out):
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)

    def prepare(self, cond: torch.Tensor, cond_mask: torch.Tensor, pooled: torch.Tensor,
                timesteps: list[int] | None = None) -> dict:
        """Everything that depends on the condition only, computed once per sampled chunk: the
        cross-attention keys/values of every block and the pooled projection. With the sampler's
        ``timesteps``, also the adaLN modulation of every block at each of them (it depends on
        (t, condition), not on z_tau), computed in one batched pass."""
        pool = self.pool_proj(pooled)
        prepared = {"cond": cond, "cond_mask": cond_mask, "pool": pool, "frame": self._frame(cond),
                    "kv": [blk.cross.keys_values(cond) for blk in self.blocks], "mod": {}}
        if timesteps:
            S, B = len(timesteps), pooled.shape[0]
            t = torch.tensor(timesteps, dtype=torch.long, device=pooled.device)
            c = (self._time(t)[:, None] + pool[None]).reshape(S * B, -1)  # (S*B, W)
            blocks = [blk.ada(c).view(S, B, -1).chunk(9, dim=-1) for blk in self.blocks]
            final = self.final_ada(c).view(S, B, -1).chunk(2, dim=-1)
            for i, ti in enumerate(timesteps):
                prepared["mod"][int(ti)] = ([tuple(m[i] for m in blk) for blk in blocks], tuple(m[i] for m in final))
        return prepared

    def _time(self, t: torch.Tensor) -> torch.Tensor:
        return self.t_mlp(timestep_embedding(t, self.config.width))

    def _frame(self, cond: torch.Tensor) -> torch.Tensor | float:
        """The frame-aligned condition (B, H, W): the first H condition tokens are the motion tokens."""
        if self.frame_proj is None:
            return 0.0
        if cond.shape[1] < self.horizon:
            raise ValueError(f"frame_condition needs >= {self.horizon} condition tokens (the motion queries first), "
                             f"got {cond.shape[1]}")
        return self.frame_proj(cond[:, : self.horizon])

    def forward(self, z: torch.Tensor, t: torch.Tensor, clean: torch.Tensor, cond: torch.Tensor | None = None,
                cond_mask: torch.Tensor | None = None, pooled: torch.Tensor | None = None,
                prepared: dict | None = None) -> torch.Tensor:
        """x0_hat (B, H, A). Pass (cond, cond_mask, pooled), or ``prepared = dit.prepare(...)``."""
        B, H, _ = z.shape
        if prepared is None:
            prepared = {"cond": cond, "cond_mask": cond_mask, "pool": self.pool_proj(pooled),
                        "frame": self._frame(cond), "kv": [None] * len(self.blocks)}
        if H != self.horizon:
            raise ValueError(f"the DiT was built for horizon {self.horizon}, got a chunk of {H}")
        mod = prepared.get("mod", {}).get(int(t[0])) if prepared.get("mod") and bool((t == t[0]).all()) else None
        return self.denoise(z, t, clean, prepared, mod)

    def denoise(self, z: torch.Tensor, t: torch.Tensor | None, clean: torch.Tensor, prepared: dict,
                mod: tuple | None = None) -> torch.Tensor:
        """The network itself: x0_hat (B, H, A) with ``prepared`` as ``forward`` builds it and, where
        given, ``mod`` = ``prepared["mod"][t]`` (then ``t`` is not read; the exported graph's path)."""
        x = self.inp(z) + self.clean_emb(clean.long()) + self.pos_emb + prepared["frame"]  # (B, H, W)
        cond, cond_mask = prepared["cond"], prepared["cond_mask"]
        if mod is None:
            c = self._time(t) + prepared["pool"]  # (B, W)
            block_mods, (shift, scale) = [None] * len(self.blocks), self.final_ada(c).chunk(2, dim=-1)
        else:
            c, (block_mods, (shift, scale)) = None, mod
        for blk, kv, m in zip(self.blocks, prepared["kv"], block_mods, strict=True):
            x = blk(x, c, cond, cond_mask, kv, m)
        return self.out(modulate(self.final_norm(x), shift, scale))  # (B, H, A)
