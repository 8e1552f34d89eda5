"""Transformer building blocks shared by the predictor, the condition fusion and the DiT."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from omega0.models.rope import AxialRoPE


class Attention(nn.Module):
    """Multi-head attention; self-attention when ``context`` is None, else cross-attention.

    RoPE (optional) rotates queries by ``x_pos`` and keys by ``ctx_pos``; ``ctx_mask``
    (B, Nk) bool marks valid keys (True = attend).
    """

    # On CPU, attention as two matmuls and a softmax: at this model's short sequences (25-72
    # tokens, head width 32) faster forward + backward than the fused SDPA kernel, the same
    # function to float rounding. False (or off CPU): F.scaled_dot_product_attention.
    math_attention: bool = True

    def __init__(self, dim: int, heads: int, rope: AxialRoPE | None = None, ctx_dim: int | None = None) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"width {dim} is not divisible by {heads} heads")
        self.heads, self.head_dim = heads, dim // heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(ctx_dim or dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        self.rope = rope

    def keys_values(self, context: torch.Tensor, ctx_pos=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(k, v), each (B, h, M, hd), of a context; precompute them when the context is reused."""
        B, M, _ = context.shape
        k, v = self.kv(context).view(B, M, 2, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)  # 2 x (B, h, M, hd)
        if self.rope is not None:
            k = self.rope(k, ctx_pos)
        return k, v

    def forward(
        self,
        x: torch.Tensor,
        context: torch.Tensor | None = None,
        x_pos: torch.Tensor | None = None,
        ctx_pos: torch.Tensor | None = None,
        ctx_mask: torch.Tensor | None = None,
        kv: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        B, N, D = x.shape
        if context is None and kv is None:
            context, ctx_pos = x, x_pos
        q = self.q(x).view(B, N, self.heads, self.head_dim).transpose(1, 2)  # (B, h, N, hd)
        k, v = kv if kv is not None else self.keys_values(context, ctx_pos)
        if self.rope is not None:
            q = self.rope(q, x_pos)
        mask = None if ctx_mask is None else ctx_mask[:, None, None, :]  # (B, 1, 1, M)
        if self.math_attention and q.device.type == "cpu" and q.shape[-2] * k.shape[-2] <= MATH_ATTENTION_MAX:
            y = math_attention(q, k, v, mask)
        else:
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)  # (B, h, N, hd)
        return self.out(y.transpose(1, 2).reshape(B, N, D))


MATH_ATTENTION_MAX = 256 * 256  # query x key tokens up to which the CPU takes the matmul form


def math_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """softmax(q k^T / sqrt(hd) + mask) v, (B, h, N, hd); ``mask`` bool, True = attend (every
    query row keeps at least one key here: the prefix's view and image tokens, the motion tokens)."""
    s = torch.matmul(q * q.shape[-1] ** -0.5, k.transpose(-1, -2))  # (B, h, N, M)
    if mask is not None:
        s = s.masked_fill(~mask, float("-inf"))
    return torch.matmul(s.softmax(dim=-1), v)


def mlp(dim: int, ratio: float = 4.0) -> nn.Sequential:
    hidden = int(dim * ratio)
    return nn.Sequential(nn.Linear(dim, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, dim))


class SelfBlock(nn.Module):
    """Pre-norm self-attention + MLP."""

    def __init__(self, dim: int, heads: int, rope: AxialRoPE | None = None, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.norm1, self.attn = nn.LayerNorm(dim), Attention(dim, heads, rope)
        self.norm2, self.mlp = nn.LayerNorm(dim), mlp(dim, mlp_ratio)

    def forward(self, x: torch.Tensor, pos: torch.Tensor | None = None,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), x_pos=pos, ctx_mask=mask)
        return x + self.mlp(self.norm2(x))


class CrossBlock(nn.Module):
    """Pre-norm cross-attention (queries attend to a context) + MLP."""

    def __init__(self, dim: int, heads: int, rope: AxialRoPE | None = None, mlp_ratio: float = 4.0) -> None:
        super().__init__()
        self.norm_q, self.norm_c = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = Attention(dim, heads, rope)
        self.norm2, self.mlp = nn.LayerNorm(dim), mlp(dim, mlp_ratio)

    def forward(
        self,
        x: torch.Tensor,
        context: torch.Tensor,
        x_pos: torch.Tensor | None = None,
        ctx_pos: torch.Tensor | None = None,
        ctx_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        x = x + self.attn(self.norm_q(x), self.norm_c(context), x_pos=x_pos, ctx_pos=ctx_pos, ctx_mask=ctx_mask)
        return x + self.mlp(self.norm2(x))
