"""Retargeting: IK on a skeleton made from the G1's own forward kinematics recovers its joints;
planted feet do not slide; joint position and speed limits hold."""

from __future__ import annotations

import mink  # noqa: F401 (pinned in the sim extra: missing, it fails)
import numpy as np
import pytest

from omega0.data.human_motion import KP, HumanMotion
from omega0.embodiment import G1_BODY_JOINTS
from omega0.sim.retarget import RetargetConfig, Retargeter, detect_contacts, gaussian_smooth
from omega0.sim.robot import BODY_VELOCITY_LIMITS, STAND_HEIGHT, STAND_JOINTS

J = {n: i for i, n in enumerate(G1_BODY_JOINTS)}
# Joints the 15 keypoints determine when the legs stand still (wrist roll/pitch/yaw move no keypoint).
ARM_WAIST = [J[n] for n in ("waist_yaw_joint", "left_shoulder_pitch_joint", "left_shoulder_roll_joint",
                            "left_elbow_joint", "right_shoulder_pitch_joint", "right_shoulder_roll_joint",
                            "right_elbow_joint")]


@pytest.fixture(scope="module")
def retargeter():
    return Retargeter()


def g1_motion(rt: Retargeter, T: int = 45):
    """A G1 motion (legs standing, arms and waist moving slowly) and its keypoints by FK."""
    goal = STAND_JOINTS.copy()
    for name, v in {"waist_yaw_joint": 0.3, "left_shoulder_pitch_joint": -0.8, "left_shoulder_roll_joint": 0.5,
                    "left_elbow_joint": 0.6, "right_shoulder_pitch_joint": 0.4, "right_shoulder_roll_joint": -0.4,
                    "right_elbow_joint": 0.9}.items():
        goal[J[name]] = v
    a = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, T))[:, None]  # smooth 0 -> 1
    joints = STAND_JOINTS[None] + a * (goal - STAND_JOINTS)[None]
    base = np.tile([0.0, 0.0, 0.0, STAND_HEIGHT], (T, 1))
    return joints, base, rt.keypoints(joints, base)


def test_ik_recovers_the_joints_of_a_g1_skeleton(retargeter):
    joints, base, kp = g1_motion(retargeter)
    out = retargeter.retarget(HumanMotion("g1", "test", kp, 30.0, 1.0, 1.32))
    assert out.keypoint_error.mean() < 0.01  # m
    np.testing.assert_allclose(out.joints[-1, ARM_WAIST], joints[-1, ARM_WAIST], atol=0.08)
    np.testing.assert_allclose(out.base[:, :2], 0.0, atol=0.01)
    np.testing.assert_allclose(out.base[:, 2], 0.0, atol=0.03)  # yaw


def test_planted_feet_do_not_slide_under_jittery_keypoints(retargeter):
    _, _, kp = g1_motion(retargeter)
    rng = np.random.default_rng(0)
    noisy = kp.copy()
    for k in ("left_ankle", "left_toe", "right_ankle", "right_toe"):
        noisy[:, KP[k], :2] += rng.normal(scale=0.01, size=(len(kp), 2))  # 1 cm jitter, too slow to lift a foot
    motion = HumanMotion("g1", "test", noisy, 30.0, 1.0, 1.32)
    cfg = RetargetConfig(contact_speed=2.0)
    sticky = Retargeter(cfg).retarget(motion)
    assert sticky.contacts.all()
    assert sticky.foot_slip.max() < 0.002  # m per frame
    loose = Retargeter(RetargetConfig(contact_height=-1.0)).retarget(motion)  # no foot is ever planted
    assert not loose.contacts.any()
    _, feet = retargeter.keypoints(loose.joints, loose.base, with_feet=True)
    moved = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)
    assert moved.max() > 0.005  # without stickiness the feet follow the jitter


def test_limits_hold(retargeter):
    _, _, kp = g1_motion(retargeter, T=30)
    fast = kp.copy()
    fast[15:, KP["left_wrist"]] += np.array([0.0, 0.0, 0.5])  # the wrist target jumps 50 cm
    out = retargeter.retarget(HumanMotion("g1", "test", fast, 30.0, 1.0, 1.32))
    lo, hi = retargeter.body_range.T
    assert np.all(out.joints >= lo - 1e-9) and np.all(out.joints <= hi + 1e-9)
    step = np.abs(np.diff(out.joints, axis=0))
    assert np.all(step <= BODY_VELOCITY_LIMITS / 30.0 + 1e-3)


def test_contact_detection_and_smoothing_helpers():
    kp = np.zeros((20, 17, 3))
    kp[:, KP["left_toe"], 2] = 0.01
    kp[:, KP["left_ankle"], 2] = 0.06
    kp[8:10, KP["left_toe"], 2] = 0.2  # a 2-frame lift (jitter): filled
    kp[:, KP["right_toe"], 2] = 0.3
    kp[:, KP["right_ankle"], 2] = 0.3
    c = detect_contacts(kp, 30.0, RetargetConfig())
    assert c[:, 0].all() and not c[:, 1].any()
    x = np.linspace(0.0, 1.0, 11)[:, None]
    np.testing.assert_allclose(gaussian_smooth(x, 1.0)[3:-3], x[3:-3], atol=1e-12)  # a line is kept
