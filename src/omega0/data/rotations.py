"""Rotation conversions, batched, for numpy arrays and torch tensors alike.

Conventions (used everywhere in omega0):
- Quaternions are (w, x, y, z), unit norm; `matrix_to_quat` returns the one with w >= 0,
  so q and -q map to the same matrix and the same 6-D representation.
- Matrices act on column vectors (v_world = R @ v_body), shape (..., 3, 3).
- The continuous 6-D representation (Zhou et al., 2019) is the first two COLUMNS of R,
  concatenated: rot6d = [R[:, 0], R[:, 1]] -> (..., 6); back by Gram-Schmidt.
- Yaw is the heading about the world z axis (z up): atan2(R[1, 0], R[0, 0]).

Every function accepts a numpy array or a torch tensor with any leading batch shape
and returns the same kind (and dtype, floats only).
"""

from __future__ import annotations

import math

import numpy as np
import torch

Array = np.ndarray | torch.Tensor

_EPS = 1e-12


def _is_torch(x: Array) -> bool:
    return isinstance(x, torch.Tensor)


def _lib(x: Array):
    return torch if _is_torch(x) else np


def _stack(xs: list, axis: int, like: Array):
    return torch.stack(xs, dim=axis) if _is_torch(like) else np.stack(xs, axis=axis)


def _check_last(x: Array, shape: tuple[int, ...], name: str) -> None:
    if tuple(x.shape[len(x.shape) - len(shape) :]) != shape:
        raise ValueError(f"{name}: expected shape (..., {', '.join(map(str, shape))}), got {tuple(x.shape)}")


def _as_float(x) -> Array:
    if _is_torch(x):
        return x if x.is_floating_point() else x.to(torch.float32)
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)


def _norm(x: Array, axis: int = -1, keepdims: bool = True) -> Array:
    if _is_torch(x):
        return torch.linalg.norm(x, dim=axis, keepdim=keepdims)
    return np.linalg.norm(x, axis=axis, keepdims=keepdims)


def _where(cond, a, b):
    return torch.where(cond, a, b) if _is_torch(a) else np.where(cond, a, b)


def quat_normalize(q: Array) -> Array:
    """Unit quaternion with w >= 0 (the canonical sign)."""
    q = _as_float(q)
    _check_last(q, (4,), "quat_normalize")
    n = _norm(q)
    if bool((n < _EPS).any()):
        raise ValueError("quat_normalize: zero-norm quaternion")
    q = q / n
    return _where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: Array) -> Array:
    """(..., 4) (w, x, y, z) -> (..., 3, 3). The input need not be normalized."""
    q = _as_float(q)
    _check_last(q, (4,), "quat_to_matrix")
    n = _norm(q)
    if bool((n < _EPS).any()):
        raise ValueError("quat_to_matrix: zero-norm quaternion")
    q = q / n
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        _stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1, q),
        _stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1, q),
        _stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1, q),
    ]
    return _stack(rows, -2, q)  # (..., 3, 3)


def matrix_to_quat(R: Array) -> Array:
    """(..., 3, 3) -> (..., 4) unit (w, x, y, z) with w >= 0 (Shepperd's method, all branches
    computed and the best-conditioned one selected per element)."""
    R = _as_float(R)
    _check_last(R, (3, 3), "matrix_to_quat")
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    m01, m02, m10, m12, m20, m21 = R[..., 0, 1], R[..., 0, 2], R[..., 1, 0], R[..., 1, 2], R[..., 2, 0], R[..., 2, 1]
    trace = m00 + m11 + m22
    # Four candidate quaternions (each scaled by 4*component), rows: (w, x, y, z).
    cands = _stack(
        [
            _stack([1 + trace, m21 - m12, m02 - m20, m10 - m01], -1, R),
            _stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1, R),
            _stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1, R),
            _stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1, R),
        ],
        -2,
        R,
    )  # (..., 4 candidates, 4)
    diag = _stack([trace, m00, m11, m22], -1, R)  # (..., 4)
    if _is_torch(R):
        best = diag.argmax(dim=-1, keepdim=True)  # (..., 1)
        q = torch.gather(cands, -2, best.unsqueeze(-1).expand(*best.shape[:-1], 1, 4)).squeeze(-2)
    else:
        best = np.argmax(diag, axis=-1)[..., None, None]  # (..., 1, 1)
        q = np.take_along_axis(cands, np.broadcast_to(best, best.shape[:-2] + (1, 4)), axis=-2)[..., 0, :]
    return quat_normalize(q)


def matrix_to_rot6d(R: Array) -> Array:
    """(..., 3, 3) -> (..., 6): the first two columns, column 0 then column 1."""
    R = _as_float(R)
    _check_last(R, (3, 3), "matrix_to_rot6d")
    if _is_torch(R):
        return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rot6d_to_matrix(d6: Array) -> Array:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns (works on unnormalized,
    non-orthogonal input such as a network output)."""
    d6 = _as_float(d6)
    _check_last(d6, (6,), "rot6d_to_matrix")
    a1, a2 = d6[..., 0:3], d6[..., 3:6]
    n1 = _norm(a1)
    b1 = a1 / _where(n1 < _EPS, n1 * 0 + _EPS, n1)
    a2p = a2 - (b1 * a2).sum(-1)[..., None] * b1
    n2 = _norm(a2p)
    b2 = a2p / _where(n2 < _EPS, n2 * 0 + _EPS, n2)
    b3 = torch.linalg.cross(b1, b2, dim=-1) if _is_torch(d6) else np.cross(b1, b2)
    return _stack([b1, b2, b3], -1, d6)  # columns -> (..., 3, 3)


def quat_to_rot6d(q: Array) -> Array:
    """(..., 4) -> (..., 6). q and -q give the same result."""
    return matrix_to_rot6d(quat_to_matrix(q))


def rot6d_to_quat(d6: Array) -> Array:
    """(..., 6) -> (..., 4) canonical (w >= 0)."""
    return matrix_to_quat(rot6d_to_matrix(d6))


def yaw_from_matrix(R: Array) -> Array:
    """Heading about world z: atan2(R[1,0], R[0,0]) -> (...,) radians in (-pi, pi]."""
    R = _as_float(R)
    _check_last(R, (3, 3), "yaw_from_matrix")
    return torch.atan2(R[..., 1, 0], R[..., 0, 0]) if _is_torch(R) else np.arctan2(R[..., 1, 0], R[..., 0, 0])


def yaw_from_quat(q: Array) -> Array:
    """Heading about world z of a (w, x, y, z) quaternion -> (...,) radians."""
    q = _as_float(q)
    _check_last(q, (4,), "yaw_from_quat")
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # |q|^2 in place of 1 keeps the ratio scale-free for unnormalized input.
    num, den = 2 * (w * z + x * y), (q * q).sum(-1) - 2 * (y * y + z * z)
    return torch.atan2(num, den) if _is_torch(q) else np.arctan2(num, den)


def yaw_to_quat(yaw: Array) -> Array:
    """(...,) heading -> (..., 4) rotation about z."""
    yaw = _as_float(yaw)
    lib = _lib(yaw)
    h = yaw / 2
    zero = h * 0
    return _stack([lib.cos(h), zero, zero, lib.sin(h)], -1, yaw)


def yaw_to_matrix(yaw: Array) -> Array:
    """(...,) heading -> (..., 3, 3) rotation about z."""
    return quat_to_matrix(yaw_to_quat(yaw))


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product a * b (apply b, then a), (..., 4)."""
    a, b = _as_float(a), _as_float(b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return _stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
        a,
    )


def axis_angle_to_quat(aa: Array) -> Array:
    """(..., 3) rotation vector (axis * angle) -> (..., 4) (w, x, y, z)."""
    aa = _as_float(aa)
    _check_last(aa, (3,), "axis_angle_to_quat")
    lib = _lib(aa)
    angle = _norm(aa)  # (..., 1)
    half = angle / 2
    small = angle < 1e-8
    # sin(h)/angle with its Taylor series near zero (1/2 - angle^2/48).
    safe = _where(small, angle * 0 + 1.0, angle)
    k = _where(small, 0.5 - angle * angle / 48.0, lib.sin(half) / safe)
    w = lib.cos(half)
    q = torch.cat([w, aa * k], dim=-1) if _is_torch(aa) else np.concatenate([w, aa * k], axis=-1)
    return q


def quat_to_axis_angle(q: Array) -> Array:
    """(..., 4) -> (..., 3) rotation vector with angle in [0, pi]."""
    q = quat_normalize(q)
    xyz = q[..., 1:]
    s = _norm(xyz)  # sin(angle/2), >= 0
    w = q[..., :1]
    angle = 2 * (torch.atan2(s, w) if _is_torch(q) else np.arctan2(s, w))
    small = s < 1e-8
    safe = _where(small, s * 0 + 1.0, s)
    k = _where(small, 2.0 + s * 0, angle / safe)  # angle/sin(angle/2) -> 2 as angle -> 0
    return xyz * k


def axis_angle_to_matrix(aa: Array) -> Array:
    return quat_to_matrix(axis_angle_to_quat(aa))


def matrix_to_axis_angle(R: Array) -> Array:
    return quat_to_axis_angle(matrix_to_quat(R))


def wrap_angle(a: Array) -> Array:
    """Wrap radians to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
