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
    factors of one fused rotation over the whole head, each (B|1, 1, N, head_dim): ``cc`` =
    [cos, cos] per axis chunk and 1 on unrotated channels, ``ss`` = [-sin, sin] and 0 there
    (x * cc + swap(x) * ss rotates every axis chunk at once and keeps the rest)."""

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
        # swap(x) = x @ swap: the halves of every axis chunk exchanged, unrotated channels kept. A
        # 0/1 permutation matrix, so each output is one input times 1 plus zeros: exact.
        perm = torch.arange(head_dim)
        for a in range(num_axes):
            lo = a * self.chunk
            perm[lo:lo + half], perm[lo + half:lo + self.chunk] = perm[lo + half:lo + self.chunk].clone(), \
                perm[lo:lo + half].clone()
        swap = torch.zeros(head_dim, head_dim)
        swap[perm, torch.arange(head_dim)] = 1.0
        self.register_buffer("swap", swap, persistent=False)

    # The fused rotation x * cc + (x @ swap) * ss (the same products and sums, so the same
    # values): 3-8x faster forward + backward, no slice/select/stack/cat copies. False: the
    # first-written form.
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
        rest = self.head_dim - self.num_axes * self.chunk
        cc = torch.stack([cos, cos], dim=-2).flatten(-3)  # (B, 1, N, axes * chunk)
        ss = torch.stack([-sin, sin], dim=-2).flatten(-3)
        if rest:
            cc = torch.cat([cc, cc.new_ones(*cc.shape[:-1], rest)], dim=-1)  # (B, 1, N, head_dim)
            ss = torch.cat([ss, ss.new_zeros(*ss.shape[:-1], rest)], dim=-1)
        return RoPEAngles(cos, sin, cc, ss)

    def forward(self, x: torch.Tensor, pos) -> torch.Tensor:
        """Rotate ``x`` (B, heads, N, head_dim) by positions (N, axes) / (B, N, axes) or by
        precomputed ``angles(pos)``. ``pos`` None returns ``x`` unchanged."""
        if pos is None:
            return x
        a = pos if isinstance(pos, tuple) else self.angles(pos)
        cos, sin = a[0], a[1]
        B, h, N, _ = x.shape
        A, half = self.num_axes, self.chunk // 2
        # (not under autocast: a bf16 x @ swap would round x)
        if self.fused_rotation and len(a) == 4 and not _autocast_on(x.device.type):
            # Per axis chunk, first half x1 cos + x2 (-sin), second half x2 cos + x1 sin: the
            # reference's products and sums; unrotated channels x * 1 + 0. No slice, stack or cat.
            xf = x.float()
            return (xf * a[2] + (xf @ self.swap.to(xf.dtype)) * a[3]).to(x.dtype)
        xr = x[..., : A * self.chunk].float().reshape(B, h, N, A, 2, half)  # (B, h, N, axes, 2, half)
        x1, x2 = xr[..., 0, :], xr[..., 1, :]
        rot = torch.stack([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-2).reshape(B, h, N, A * self.chunk)
        if A * self.chunk == self.head_dim:
            return rot.to(x.dtype)
        return torch.cat([rot.to(x.dtype), x[..., A * self.chunk :]], dim=-1)


def _autocast_on(device_type: str) -> bool:
    try:
        return torch.is_autocast_enabled(device_type)
    except RuntimeError:  # a device type autocast does not know (meta): never on
        return False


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
