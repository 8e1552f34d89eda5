import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from omega0.data import rotations as rot


def _random_quats(rng, n):
    q_xyzw = Rotation.random(n, random_state=rng.integers(1 << 31)).as_quat()
    return q_xyzw[:, [3, 0, 1, 2]]  # scipy is (x, y, z, w)


def test_quat_to_matrix_matches_scipy(rng):
    q = _random_quats(rng, 500)
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(rot.quat_to_matrix(q), ref, atol=1e-12)
    # unnormalized input is normalized first
    np.testing.assert_allclose(rot.quat_to_matrix(3.0 * q), ref, atol=1e-12)


def test_matrix_to_quat_matches_scipy_and_canonical_sign(rng):
    R = Rotation.random(500, random_state=1).as_matrix()
    q = rot.matrix_to_quat(R)
    ref = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    ref = ref * np.where(ref[:, :1] < 0, -1, 1)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(q, ref, atol=1e-10)


def test_near_180_degree_rotations_are_stable():
    # trace ~ -1: the branch that fails naively
    R = Rotation.from_rotvec(np.array([[np.pi, 0, 0], [0, np.pi - 1e-9, 0], [0, 0, -np.pi], [1, 1, 0]])
                             * [[1], [1], [1], [np.pi / np.sqrt(2)]]).as_matrix()
    np.testing.assert_allclose(rot.quat_to_matrix(rot.matrix_to_quat(R)), R, atol=1e-9)


def test_rot6d_round_trip_and_sign_invariance(rng):
    q = _random_quats(rng, 1000)
    d6 = rot.quat_to_rot6d(q)
    assert d6.shape == (1000, 6)
    np.testing.assert_allclose(d6, rot.quat_to_rot6d(-q), atol=1e-15)
    # first two columns
    R = rot.quat_to_matrix(q)
    np.testing.assert_allclose(d6[:, :3], R[:, :, 0])
    np.testing.assert_allclose(d6[:, 3:], R[:, :, 1])
    q_back = rot.rot6d_to_quat(d6)
    q_canon = q * np.where(q[:, :1] < 0, -1, 1)
    assert np.abs(q_back - q_canon).max() < 1e-6
    assert np.abs(rot.rot6d_to_matrix(d6) - R).max() < 1e-6


def test_rot6d_gram_schmidt_orthonormalizes_noisy_input(rng):
    d6 = rng.normal(size=(200, 6))
    R = rot.rot6d_to_matrix(d6)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_torch_matches_numpy_batched(rng):
    q = _random_quats(rng, 24).reshape(2, 3, 4, 4)
    for fn in (rot.quat_to_matrix, rot.quat_to_rot6d, rot.yaw_from_quat, rot.axis_angle_to_quat):
        x = q if fn is not rot.axis_angle_to_quat else q[..., 1:]
        a = fn(x)
        b = fn(torch.from_numpy(x))
        assert isinstance(b, torch.Tensor) and b.dtype == torch.float64
        np.testing.assert_allclose(b.numpy(), a, atol=1e-12)
    R = rot.quat_to_matrix(q)
    for fn in (rot.matrix_to_quat, rot.matrix_to_rot6d, rot.yaw_from_matrix):
        np.testing.assert_allclose(fn(torch.from_numpy(R)).numpy(), fn(R), atol=1e-12)
    d6 = rot.matrix_to_rot6d(R)
    np.testing.assert_allclose(rot.rot6d_to_matrix(torch.from_numpy(d6)).numpy(), rot.rot6d_to_matrix(d6), atol=1e-12)
    # float32 stays float32 and gradients flow through Gram-Schmidt
    d = torch.randn(5, 6, requires_grad=True)
    out = rot.rot6d_to_matrix(d)
    assert out.dtype == torch.float32
    out.sum().backward()
    assert torch.isfinite(d.grad).all()


def test_yaw_matches_scipy_zyx(rng):
    q = _random_quats(rng, 300)
    yaw_ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, 0]
    np.testing.assert_allclose(rot.yaw_from_quat(q), yaw_ref, atol=1e-9)
    np.testing.assert_allclose(rot.yaw_from_matrix(rot.quat_to_matrix(q)), yaw_ref, atol=1e-9)
    yaws = rng.uniform(-np.pi, np.pi, 50)
    np.testing.assert_allclose(rot.yaw_from_quat(rot.yaw_to_quat(yaws)), yaws, atol=1e-12)


def test_axis_angle_matches_scipy(rng):
    rv = Rotation.random(300, random_state=2).as_rotvec()
    rv[0] = 0.0
    rv[1] = [1e-10, 0, 0]
    np.testing.assert_allclose(rot.axis_angle_to_matrix(rv), Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_axis_angle(rot.axis_angle_to_quat(rv)), rv, atol=1e-9)


def test_quat_multiply_matches_scipy(rng):
    a, b = _random_quats(rng, 100), _random_quats(rng, 100)
    ref = (Rotation.from_quat(a[:, [1, 2, 3, 0]]) * Rotation.from_quat(b[:, [1, 2, 3, 0]])).as_matrix()
    np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_multiply(a, b)), ref, atol=1e-12)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        rot.quat_to_matrix(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="zero-norm"):
        rot.quat_to_matrix(np.zeros(4))
    with pytest.raises(ValueError, match="6"):
        rot.rot6d_to_matrix(np.zeros((2, 5)))


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra.numpy import arrays  # noqa: E402


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, (4,), elements=st.floats(-10, 10)).filter(lambda q: np.linalg.norm(q) > 1e-3))
def test_property_quat_rot6d_round_trip(q):
    q_canon = q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)
    back = rot.rot6d_to_quat(rot.quat_to_rot6d(q))
    # w ~ 0 leaves the sign ambiguous: compare rotations, and quaternions up to sign
    assert min(np.abs(back - q_canon).max(), np.abs(back + q_canon).max()) < 1e-6
    np.testing.assert_allclose(rot.quat_to_matrix(back), rot.quat_to_matrix(q), atol=1e-9)
