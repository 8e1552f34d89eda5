"""Human motion reader and canonicalization: z-up, zero-yaw, ground, height scale, 30 Hz; bad files refused."""

from __future__ import annotations

import numpy as np
import pytest

from omega0.data.human_motion import (
    G1_HEIGHT,
    KP,
    SKELETONS,
    MotionFormatError,
    RawMotion,
    canonicalize,
    find_holosoma_wheel,
    heading_yaw,
    load_npz,
    resample,
    save_npz,
)
from omega0.data.motion import Y_UP_TO_Z_UP

NAMES = tuple(SKELETONS["smpl"].values())


def standing_person(height: float = 1.8) -> np.ndarray:
    """(J, 3) joints of a person facing +x with the left side at +y, feet on z = 0 (smpl names)."""
    s = height / 1.8
    p = {
        "spine2": (0.0, 0.0, 1.25), "head": (0.02, 0.0, 1.64),
        "left_hip": (0.0, 0.09, 0.92), "right_hip": (0.0, -0.09, 0.92),
        "left_knee": (0.01, 0.10, 0.50), "right_knee": (0.01, -0.10, 0.50),
        "left_ankle": (-0.02, 0.10, 0.08), "right_ankle": (-0.02, -0.10, 0.08),
        "left_foot": (0.12, 0.11, 0.0), "right_foot": (0.12, -0.11, 0.0),
        "left_shoulder": (0.0, 0.18, 1.45), "right_shoulder": (0.0, -0.18, 1.45),
        "left_elbow": (0.0, 0.22, 1.18), "right_elbow": (0.0, -0.22, 1.18),
        "left_wrist": (0.05, 0.24, 0.93), "right_wrist": (0.05, -0.24, 0.93),
    }
    return np.array([p[n] for n in NAMES]) * s


def moving_sequence(T: int = 121, yaw: float = 0.9, offset=(2.0, -1.0, 0.3), height: float = 1.8) -> np.ndarray:
    """The standing person walking forward at 0.5 m/s (in its own heading), turned by `yaw`, moved by offset."""
    base = standing_person(height)
    t = np.arange(T) / 120.0
    seq = base[None] + np.stack([0.5 * t, np.zeros(T), np.zeros(T)], axis=1)[:, None, :]
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return seq @ R.T + np.asarray(offset)


def test_canonicalize_zero_yaw_ground_scale_and_rate():
    pos = moving_sequence()
    m = canonicalize(RawMotion("walk", "test", pos, NAMES, fps=120.0, height=1.8))
    assert m.fps == 30.0 and m.frames == 31  # 1 s at 120 Hz -> 0..1 s at 30 Hz
    assert m.scale == pytest.approx(G1_HEIGHT / 1.8)
    kp = m.keypoints
    assert abs(heading_yaw(kp[:1])[0]) < 1e-9
    np.testing.assert_allclose(kp[0, KP["pelvis"], :2], 0.0, atol=1e-9)
    # ground: the offset's z is removed, the toes are on z = 0
    assert kp[:, KP["left_toe"], 2].min() == pytest.approx(0.0, abs=1e-9)
    # height scale: the head sits at 1.64 * 1.32 / 1.8 above the ground less the 0.3 m offset
    np.testing.assert_allclose(kp[:, KP["head"], 2], 1.64 * m.scale, atol=1e-9)
    # the walk is along the new +x at 0.5 m/s (scaled); nothing sideways
    pelvis = kp[:, KP["pelvis"]]
    np.testing.assert_allclose(pelvis[-1, :2], [0.5 * m.scale, 0.0], atol=1e-9)
    np.testing.assert_allclose(np.diff(pelvis[:, 0]), 0.5 * m.scale / 30.0, atol=1e-9)


def test_y_up_input_gives_the_same_canonical_motion():
    pos = moving_sequence()
    y_up = pos @ np.linalg.inv(Y_UP_TO_Z_UP).T  # express the z-up motion in a y-up world
    a = canonicalize(RawMotion("z", "test", pos, NAMES, 120.0, "z", 1.8))
    b = canonicalize(RawMotion("y", "test", y_up, NAMES, 120.0, "y", 1.8))
    np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-9)


def test_height_is_estimated_when_not_given():
    m = canonicalize(RawMotion("walk", "test", moving_sequence(height=1.6), NAMES, 120.0))
    assert m.subject_height == pytest.approx(1.6, rel=0.05)
    assert m.keypoints[:, KP["head"], 2].max() == pytest.approx(1.64 / 1.8 * 1.32 * 1.6 / m.subject_height, rel=1e-6)


def test_resample_is_exact_at_shared_instants():
    x = np.random.default_rng(0).normal(size=(9, 2, 3))
    y = resample(x, 120.0, 30.0)
    assert y.shape == (3, 2, 3)
    np.testing.assert_allclose(y, x[::4])


def test_npz_round_trip(tmp_path):
    raw = RawMotion("walk", "npz", moving_sequence(), NAMES, 120.0, "z", 1.8)
    save_npz(tmp_path / "walk.npz", raw)
    back = load_npz(tmp_path / "walk.npz")
    assert back.joint_names == NAMES and back.fps == 120.0 and back.height == pytest.approx(1.8)
    np.testing.assert_allclose(back.positions, raw.positions, atol=1e-6)


@pytest.mark.parametrize("change, match", [
    (dict(positions=np.zeros((10, 16))), r"\(T, J, 3\)"),
    (dict(positions=np.zeros((1, 16, 3))), "at least 2 frames"),
    (dict(joint_names=NAMES[:-1]), "16 joints but 15 joint names"),
    (dict(joint_names=("a",) * 16), "repeat"),
    (dict(joint_names=tuple(f"j{i}" for i in range(16))), "unknown skeleton"),
    (dict(fps=0.0), "fps"),
    (dict(up="x"), "up axis"),
    (dict(height=3.5), "height"),
])
def test_malformed_motions_are_refused(change, match):
    kw = dict(name="bad", source="test", positions=moving_sequence(T=10), joint_names=NAMES, fps=120.0)
    kw.update(change)
    with pytest.raises(MotionFormatError, match=match):
        RawMotion(**kw)


def test_nan_positions_are_refused_with_the_frame():
    pos = moving_sequence(T=10)
    pos[7, 3, 1] = np.nan
    with pytest.raises(MotionFormatError, match="frame 7"):
        RawMotion("bad", "test", pos, NAMES, 120.0)


def test_malformed_files_are_refused(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(MotionFormatError, match="not a readable"):
        load_npz(tmp_path / "junk.npz")
    np.savez(tmp_path / "nokey.npz", positions=moving_sequence(T=5))
    with pytest.raises(MotionFormatError, match="joint_positions"):
        load_npz(tmp_path / "nokey.npz")
    np.savez(tmp_path / "nonames.npz", joint_positions=moving_sequence(T=5), fps=30.0)
    with pytest.raises(MotionFormatError, match="joint_names"):
        load_npz(tmp_path / "nonames.npz")


# ------------------------------------------------------------------ the real data, where present
needs_wheel = pytest.mark.skipif(find_holosoma_wheel() is None,
                                 reason="holosoma-retargeting wheel not downloaded (make human-data)")


@needs_wheel
def test_holosoma_demo_data_reads_and_canonicalizes():
    from omega0.data.human_motion import HolosomaData

    data = HolosomaData.open()
    assert len(data.climbs) == 5 and len(data.omomo) == 2
    assert len(data.mocap_joints) == 53 and len(data.smplh_joints) == 52
    raws = data.motions(max_frames=240)
    for raw in raws:
        m = canonicalize(raw)
        assert abs(heading_yaw(m.keypoints[:1])[0]) < 1e-6
        assert m.keypoints[..., 2].min() > -0.05  # nothing far below the ground
        head = m.keypoints[0, KP["head"], 2] - m.keypoints[0, KP["left_toe"], 2]
        assert 0.9 < head < 1.35, (raw.name, head)  # a G1-sized person
    climb = raws[0]
    assert climb.positions.shape == (240, 53, 3) and canonicalize(climb).frames == 60  # 120 Hz -> 30 Hz
    assert canonicalize(climb).scale == pytest.approx(G1_HEIGHT / 1.78)
