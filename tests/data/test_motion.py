import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omega0.data import motion
from omega0.data.rotations import quat_to_matrix, yaw_from_quat


def _trajectory(rng, T=50):
    yaw = np.cumsum(rng.normal(0, 0.05, T)) + 1.3
    eul = np.stack([yaw, rng.normal(0, 0.1, T), rng.normal(0, 0.1, T)], axis=1)  # ZYX
    q = Rotation.from_euler("ZYX", eul).as_quat()[:, [3, 0, 1, 2]]
    pos = np.cumsum(rng.normal(0, 0.02, (T, 3)), axis=0) + [2.0, -1.0, 0.8]
    return pos, q


def test_zero_yaw_first_frame_faces_x_and_relative_motion_is_preserved(rng):
    pos, q = _trajectory(rng)
    p2, q2 = motion.zero_yaw(pos, q)
    assert abs(yaw_from_quat(q2[0])) < 1e-12
    np.testing.assert_allclose(p2[0], [0.0, 0.0, pos[0, 2]], atol=1e-12)
    # heights and distances unchanged; yaw shifted by a constant
    np.testing.assert_allclose(p2[:, 2], pos[:, 2])
    np.testing.assert_allclose(np.linalg.norm(np.diff(p2, axis=0), axis=1),
                               np.linalg.norm(np.diff(pos, axis=0), axis=1))
    dyaw = np.angle(np.exp(1j * (yaw_from_quat(q2) - yaw_from_quat(q))))
    np.testing.assert_allclose(dyaw, -yaw_from_quat(q[0]), atol=1e-9)
    # positions in the root frame are invariant: R_t^T (p_s - p_t)
    R, R2 = quat_to_matrix(q), quat_to_matrix(q2)
    local = np.einsum("ij,i->j", R[10], pos[30] - pos[10])
    local2 = np.einsum("ij,i->j", R2[10], p2[30] - p2[10])
    np.testing.assert_allclose(local, local2, atol=1e-12)


def test_zero_yaw_without_recenter_keeps_norms(rng):
    pos, q = _trajectory(rng)
    p2, _ = motion.zero_yaw(pos, q, recenter=False)
    np.testing.assert_allclose(np.linalg.norm(p2[:, :2], axis=1), np.linalg.norm(pos[:, :2], axis=1))


def test_y_up_to_z_up():
    # a y-up body standing upright (identity) with its up axis +y: after canonicalization up is +z
    pos = np.array([[1.0, 2.0, 3.0]])
    q = np.array([[1.0, 0.0, 0.0, 0.0]])
    p2, q2 = motion.y_up_to_z_up(pos, q)
    np.testing.assert_allclose(p2, [[1.0, -3.0, 2.0]], atol=1e-12)
    R = quat_to_matrix(q2[0])
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=1e-12)  # body up (+y) now world +z


def test_smpl_helpers(rng):
    T = 20
    smpl = rng.normal(0, 0.3, (T, 75))
    out = motion.smpl_zero_yaw(motion.smpl_y_up_to_z_up(smpl))
    assert out.shape == (T, 75)
    np.testing.assert_allclose(out[:, 3:72], smpl[:, 3:72])  # body pose untouched
    from omega0.data.rotations import axis_angle_to_quat

    assert abs(yaw_from_quat(axis_angle_to_quat(out[0, :3]))) < 1e-9
    with pytest.raises(ValueError, match="75"):
        motion.smpl_zero_yaw(np.zeros((3, 74)))


def test_bad_trajectory_shapes():
    with pytest.raises(ValueError, match=r"\(T, 3\)"):
        motion.zero_yaw(np.zeros((5, 2)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match=r"\(T, 4\)"):
        motion.zero_yaw(np.zeros((5, 3)), np.zeros((4, 4)))
