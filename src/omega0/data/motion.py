"""Motion preprocessing: heading (yaw) normalization and up-axis canonicalization.

Root trajectories are positions (T, 3) and orientations as (w, x, y, z) quaternions (T, 4)
in a z-up world. `zero_yaw` rotates a whole trajectory about the world z axis so the first
frame faces +x (positions and orientations with the same rotation, so relative motion is
unchanged), optionally moving the first frame's ground projection to the origin.
`y_up_to_z_up` canonicalizes sources recorded y-up (most mocap / SMPL data: +y up, the
subject facing +z) to omega0's z-up world.

SMPL vectors (75-D: 24 joints x 3 axis-angle, then 3 root translation) get the same
operations through `smpl_zero_yaw` / `smpl_y_up_to_z_up`. Simplification: SMPL's global
orientation rotates about the pelvis joint while its translation is of the model origin;
the pelvis offset (a few cm, shape-dependent) is ignored here, as most retargeting
pipelines do.
"""

from __future__ import annotations

import numpy as np

from omega0.data.keys import SMPL_DIM
from omega0.data.rotations import (
    axis_angle_to_quat,
    quat_multiply,
    quat_normalize,
    quat_to_axis_angle,
    quat_to_matrix,
    yaw_from_quat,
    yaw_to_quat,
)

# Rotation taking a y-up frame to a z-up frame: +90 degrees about x (y -> z, z -> -y).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_Y_UP_TO_Z_UP_QUAT = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])


def _check_traj(pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pos = np.asarray(pos, dtype=np.float64)
    quat = np.asarray(quat, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"root positions must be (T, 3), got {pos.shape}")
    if quat.shape != (pos.shape[0], 4):
        raise ValueError(f"root orientations must be (T, 4) (w, x, y, z) matching positions {pos.shape}, got "
                         f"{quat.shape}")
    if pos.shape[0] == 0:
        raise ValueError("empty trajectory")
    return pos, quat


def heading(quat: np.ndarray) -> np.ndarray:
    """Yaw (radians) of each (w, x, y, z) orientation about world z, (T,)."""
    return np.asarray(yaw_from_quat(np.asarray(quat, dtype=np.float64)))


def zero_yaw(
    pos: np.ndarray, quat: np.ndarray, recenter: bool = True, yaw: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Rotate a root trajectory about world z by -yaw0 (yaw0 = first frame's heading, or `yaw`).

    Every position and orientation gets the same rotation, so velocities, relative poses and
    heights are preserved. With `recenter`, the first frame's (x, y) is moved to the origin
    first (z is kept). Returns (positions (T, 3), orientations (T, 4), w >= 0), float64.
    """
    pos, quat = _check_traj(pos, quat)
    y0 = float(heading(quat[:1])[0]) if yaw is None else float(yaw)
    if recenter:
        pos = pos - np.array([pos[0, 0], pos[0, 1], 0.0])
    q_inv = yaw_to_quat(np.array(-y0))  # (4,)
    R_inv = quat_to_matrix(q_inv)  # (3, 3)
    new_pos = pos @ R_inv.T
    new_quat = quat_normalize(quat_multiply(np.broadcast_to(q_inv, quat.shape), quat))
    return new_pos, new_quat


def y_up_to_z_up(pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Express a y-up trajectory in a z-up world (a change of world frame: R' = C R, p' = C p)."""
    pos, quat = _check_traj(pos, quat)
    new_pos = pos @ Y_UP_TO_Z_UP.T
    c = np.broadcast_to(_Y_UP_TO_Z_UP_QUAT, quat.shape)
    return new_pos, quat_normalize(quat_multiply(c, quat))


def _split_smpl(smpl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    smpl = np.asarray(smpl, dtype=np.float64)
    if smpl.ndim != 2 or smpl.shape[1] != SMPL_DIM:
        raise ValueError(f"SMPL motion must be (T, {SMPL_DIM}) (24x3 axis-angle + 3 translation), got {smpl.shape}")
    return smpl[:, :3], smpl[:, 3:72], smpl[:, 72:75]


def _join_smpl(root_aa: np.ndarray, body: np.ndarray, trans: np.ndarray) -> np.ndarray:
    return np.concatenate([root_aa, body, trans], axis=1)


def smpl_zero_yaw(smpl: np.ndarray, recenter: bool = True) -> np.ndarray:
    """Zero-yaw normalization of a z-up SMPL sequence (T, 75): root orientation and translation
    rotated together; body joint rotations (local) are unchanged."""
    root_aa, body, trans = _split_smpl(smpl)
    pos, quat = zero_yaw(trans, axis_angle_to_quat(root_aa), recenter=recenter)
    return _join_smpl(quat_to_axis_angle(quat), body, pos)


def smpl_y_up_to_z_up(smpl: np.ndarray) -> np.ndarray:
    """Canonicalize a y-up SMPL sequence (T, 75) to z-up."""
    root_aa, body, trans = _split_smpl(smpl)
    pos, quat = y_up_to_z_up(trans, axis_angle_to_quat(root_aa))
    return _join_smpl(quat_to_axis_angle(quat), body, pos)
