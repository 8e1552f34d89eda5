"""Rotary position embedding, implemented once and parameterised by axes.

The joint predictor places every token in one shared coordinate frame of three axes,
(t, row, col):

* motion queries   use axis t only            (1-D RoPE along the action horizon),
* image tokens     use axes row, col          (2-D RoPE over patch coordinates),
* video queries    use axes t, row, col       (3-D RoPE over the Wan latent grid),
* text, view and VLM tokens use none          (their rotation is the identity).

The head dimension is split into one even-sized chunk per axis; chunk ``a`` is rotated by
angles ``pos[..., a] * freqs``. Because a rotation by angle ``p`` followed by the inverse
rotation by ``p'`` is the rotation by ``p - p'``, the logit ``<R(p) q, R(p') k>`` depends
only on ``p - p'`` along every axis (tests/models/test_rope.py checks it). A token that
"has no RoPE" is given position 0 on every axis and a rotation-free flag, which makes its
rotation the identity.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

AXIS_T, AXIS_ROW, AXIS_COL = 0, 1, 2
NUM_AXES = 3


class RoPEAngles(NamedTuple):
    """``AxialRoPE.angles``: (cos, sin), each (B|1, 1, N, axes, half), and the same as the
    factors of one fused rotation, each (B|1, 1, N, axes, 2, half): ``cc`` = [cos, cos] and
    ``ss`` = [-sin, sin] (x * cc + swap(x) * ss rotates every axis chunk at once)."""

    cos: torch.Tensor
    sin: torch.Tensor
    cc: torch.Tensor
    ss: torch.Tensor


class AxialRoPE(nn.Module):
    """RoPE over ``num_axes`` position axes for a head of width ``head_dim``.

    ``head_dim`` is split into ``num_axes`` chunks of ``2 * (head_dim // (2 * num_axes))``
    channels; leftover channels are not rotated.
    """

    def __init__(self, head_dim: int, num_axes: int = NUM_AXES, theta: float = 100.0) -> None:
        super().__init__()
        if head_dim < 2 * num_axes:
            raise ValueError(f"head_dim {head_dim} is too small for {num_axes}-axis RoPE (needs >= {2 * num_axes})")
        self.head_dim = head_dim
        self.num_axes = num_axes
        self.chunk = 2 * (head_dim // (2 * num_axes))
        half = self.chunk // 2
        freqs = 1.0 / (theta ** (torch.arange(half, dtype=torch.float32) / half))
        self.register_buffer("freqs", freqs, persistent=False)

    # The fused rotation x * cc + swap(x) * ss (the same products and sums, so the same values):
    # fewer ops and no select/stack copies forward or backward. False: the first-written form.
    fused_rotation: bool = True

    def angles(self, pos: torch.Tensor) -> RoPEAngles:
        """Precompute (cos, sin), each (B|1, 1, N, axes, half), for positions (N, axes) or (B, N, axes)
        (and their fused-rotation factors, see RoPEAngles).

        Compute once per forward and pass them instead of positions to every layer.
        """
        if pos.shape[-1] != self.num_axes:
            raise ValueError(f"RoPE positions have {pos.shape[-1]} axes, expected {self.num_axes}")
        if pos.dim() == 2:
            pos = pos.unsqueeze(0)  # (1, N, axes)
        ang = pos.to(torch.float32)[..., None] * self.freqs.to(pos.device)  # (B, N, axes, half)
        cos, sin = ang.cos().unsqueeze(1), ang.sin().unsqueeze(1)  # (B, 1, N, axes, half)
        return RoPEAngles(cos, sin, torch.stack([cos, cos], dim=-2), torch.stack([-sin, sin], dim=-2))

    def forward(self, x: torch.Tensor, pos) -> torch.Tensor:
        """Rotate ``x`` (B, heads, N, head_dim) by positions (N, axes) / (B, N, axes) or by
        precomputed ``angles(pos)``. ``pos`` None returns ``x`` unchanged."""
        if pos is None:
            return x
        a = pos if isinstance(pos, tuple) else self.angles(pos)
        cos, sin = a[0], a[1]
        B, h, N, _ = x.shape
        A, half = self.num_axes, self.chunk // 2
        if self.fused_rotation and len(a) == 4:
            # unflatten keeps x's layout (no copy of a transposed q); out[..., 0, :] = x1 cos + x2 (-sin),
            # out[..., 1, :] = x2 cos + x1 sin: the reference's products and sums.
            xr = x[..., : A * self.chunk].float().unflatten(-1, (A, 2, half))  # (B, h, N, axes, 2, half)
            rot = (xr * a[2] + xr.flip(-2) * a[3]).flatten(-3)
        else:
            xr = x[..., : A * self.chunk].float().reshape(B, h, N, A, 2, half)  # (B, h, N, axes, 2, half)
            x1, x2 = xr[..., 0, :], xr[..., 1, :]
            rot = torch.stack([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-2).reshape(B, h, N, A * self.chunk)
        if A * self.chunk == self.head_dim:
            return rot.to(x.dtype)
        return torch.cat([rot.to(x.dtype), x[..., A * self.chunk :]], dim=-1)


def grid_positions(
    t: int, rows: int, cols: int, *, t_offset: float = 0.0, t_scale: float = 1.0, cell: float = 1.0
) -> torch.Tensor:
    """(t*rows*cols, 3) positions (t, row, col) of a row-major grid; t = index * t_scale + t_offset.

    Time is measured in control steps (= video frames at 30 Hz), so motion queries and
    video queries share the t axis.

    Spatial coordinates are token centres measured in units of 1/16 of the frame side
    (``cell`` = 16 * token stride / frame size), so that V-JEPA patches and Wan latent cells of
    different strides share one spatial frame.
    """
    tt, rr, cc = torch.meshgrid(
        torch.arange(t, dtype=torch.float32),
        torch.arange(rows, dtype=torch.float32),
        torch.arange(cols, dtype=torch.float32),
        indexing="ij",
    )
    rr = (rr + 0.5) * cell - 0.5
    cc = (cc + 0.5) * cell - 0.5
    return torch.stack([tt * t_scale + t_offset, rr, cc], dim=-1).reshape(-1, 3)  # (t*rows*cols, 3)


def time_positions(n: int, offset: float = 0.0) -> torch.Tensor:
    """(n, 3) positions along axis t only (row = col = 0)."""
    pos = torch.zeros(n, 3)
    pos[:, AXIS_T] = torch.arange(n, dtype=torch.float32) + offset
    return pos


def no_positions(n: int) -> torch.Tensor:
    """(n, 3) zeros: the identity rotation (text, view and VLM tokens)."""
    return torch.zeros(n, 3)
