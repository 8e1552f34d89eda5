"""Whole-body IK and the stepping gait (no World needed)."""

import numpy as np
import pytest

from omega0.sim.motion.gait import GaitConfig, GaitGenerator
from omega0.sim.motion.ik import NOMINAL_POSTURE, IKTargets, WholeBodyIK, get_ik_config
from omega0.sim.motion.planner import MotionPlanner, ReferenceStream
from omega0.sim.motion.robot_model import foot_site_height
from omega0.sim.types import WholeBodyTarget


@pytest.fixture(scope="module")
def ik():
    return WholeBodyIK()


def _feet(z=None):
    z = foot_site_height() if z is None else z
    return np.array([0.0, 0.119, z, 0.0]), np.array([0.0, -0.119, z, 0.0])


def test_ik_reaches_palm_targets_with_feet_fixed(ik):
    lf, rf = _feet()
    cases = [
        (0.75, 0.0, [0.32, 0.18, 0.95], [0.35, -0.15, 0.85]),  # table height, both hands
        (0.62, 0.45, [0.40, 0.10, 0.55], None),  # squat + bend to a low drawer
        (0.75, 0.0, None, [0.30, -0.20, 1.15]),  # up to a high shelf
    ]
    for height, pitch, lp, rp in cases:
        t = IKTargets(height, lf, rf, left_palm=None if lp is None else np.array(lp),
                      right_palm=None if rp is None else np.array(rp), torso_pitch=pitch)
        res = ik.solve(t)
        assert res.foot_error < 3e-3, (height, res.foot_error)
        for side, err in res.palm_error.items():
            assert err < 0.01, (height, side, err)
        assert np.all(res.joints >= ik.lower - 1e-9) and np.all(res.joints <= ik.upper + 1e-9)
        # Forward kinematics of the answer really puts the palm there.
        pos = ik.forward(res.joints, height)
        if lp is not None:
            np.testing.assert_allclose(pos["left_palm"], lp, atol=0.01)


def test_ik_lower_pelvis_bends_knees(ik):
    lf, rf = _feet()
    from omega0.embodiment import G1_BODY_JOINTS

    knee = G1_BODY_JOINTS.index("left_knee_joint")
    high = ik.solve(IKTargets(0.76, lf, rf)).joints[knee]
    low = ik.solve(IKTargets(0.60, lf, rf)).joints[knee]
    assert low > high + 0.5


def test_ik_unreachable_target_reports_error(ik):
    lf, rf = _feet()
    res = ik.solve(IKTargets(0.75, lf, rf, left_palm=np.array([1.5, 0.2, 1.0])))
    assert res.palm_error["left"] > 0.5  # the arm is ~0.45 m long: the error is reported, not hidden


def test_ik_preset_lookup():
    assert get_ik_config("sim").iterations > 0
    with pytest.raises(KeyError, match="did you mean"):
        get_ik_config("smi")


def test_gait_alternates_feet_and_keeps_stance_fixed():
    gait = GaitGenerator(np.zeros(3), GaitConfig())
    pose = np.zeros(3)
    v = np.array([0.3, 0.0])
    lifts, stance_moves = [], []
    prev = None
    for _ in range(120):
        pose = pose + np.array([v[0] / 30.0, 0.0, 0.0])
        feet = gait.tick(pose, v, 0.0)
        lifts.append((feet["left"][2], feet["right"][2]))
        if prev is not None:
            for side in ("left", "right"):
                if feet[side][2] == 0.0 and prev[side][2] == 0.0:  # in stance at both frames
                    stance_moves.append(np.linalg.norm(feet[side][:2] - prev[side][:2]))
        prev = feet
    lifts = np.array(lifts)
    up = lifts > 1e-3
    assert not np.any(up[:, 0] & up[:, 1]), "both feet in the air"
    # Swing phases alternate left/right.
    order = []
    for t in range(1, len(up)):
        for k, side in enumerate(("left", "right")):
            if up[t, k] and not up[t - 1, k]:
                order.append(side)
    assert len(order) >= 8
    assert all(a != b for a, b in zip(order[:-1], order[1:], strict=True)), order
    assert max(stance_moves) < 1e-9  # a stance foot never slides
    # The feet keep up with the base: 0.3 m/s for 4 s -> ~1.2 m travelled.
    assert feet["left"][0] > 0.9 and feet["right"][0] > 0.9


def test_gait_stands_when_still():
    gait = GaitGenerator(np.zeros(3))
    for _ in range(30):
        feet = gait.tick(np.zeros(3), np.zeros(2), 0.0)
        assert feet["left"][2] == 0.0 and feet["right"][2] == 0.0
    assert gait.steps_taken == 0


def test_planner_walk_and_turn_reach_goal_smoothly():
    planner = MotionPlanner([0.0, 0.0, 0.0])
    frames = list(planner.walk_to([0.8, -0.3, 0.0])) + list(planner.walk_to([0.8, -0.3, np.pi / 2]))
    assert np.hypot(planner.pose[0] - 0.8, planner.pose[1] + 0.3) < 0.03
    assert abs(planner.pose[2] - np.pi / 2) < 0.05
    assert planner.gait.steps_taken >= 6  # walking and turning in place both step
    joints = np.array([f.target.joints for f in frames])  # (T, 29)
    assert np.isfinite(joints).all()
    assert np.abs(np.diff(joints, axis=0)).max() * 30 < 8.0  # rad/s, below the World's limits
    # Integrating the frames' base commands (as the World does) reproduces the planned pose.
    pose = np.zeros(3)
    for f in frames:
        t = f.target
        ym = pose[2] + 0.5 * t.yaw_rate / 30  # the World's midpoint rule
        c, s = np.cos(ym), np.sin(ym)
        pose[:2] += np.array([c * t.base_velocity[0] - s * t.base_velocity[1],
                              s * t.base_velocity[0] + c * t.base_velocity[1]]) / 30
        pose[2] += t.yaw_rate / 30
    np.testing.assert_allclose(pose, planner.pose, atol=1e-6)


def test_reference_stream_windows():
    planner = MotionPlanner([0.0, 0.0, 0.0])
    stream = ReferenceStream(planner, planner.move(palms={"right": [0.35, -0.15, 0.9]}))
    first = stream.window(10)
    assert len(first) == 10 and all(isinstance(f, WholeBodyTarget) for f in first)
    second = stream.window(10)
    np.testing.assert_array_equal(second[0].joints, first[1].joints)  # consumed one frame
    for _ in range(200):
        stream.window(10)
    assert stream.done
    np.testing.assert_allclose(planner.palm_world("right"), [0.35, -0.15, 0.9], atol=0.01)


def test_gait_steps_when_turning_in_place_and_side_stepping():
    for vel, yaw_rate in ((np.zeros(2), 0.6), (np.array([0.0, 0.15]), 0.0)):
        gait = GaitGenerator(np.zeros(3))
        pose = np.zeros(3)
        swings = []
        for _ in range(90):
            pose = pose + np.array([vel[0] / 30, vel[1] / 30, yaw_rate / 30])
            feet = gait.tick(pose, vel, yaw_rate)
            swings.append(gait.swing)
        assert gait.steps_taken >= 4, (vel, yaw_rate)
        started = [s for a, s in zip([None] + swings[:-1], swings, strict=True) if s is not None and s != a]
        assert all(a != b for a, b in zip(started[:-1], started[1:], strict=True))
        # Feet follow the base: each foot ends near its home beside the turned/moved pelvis.
        for side, sgn in (("left", 1.0), ("right", -1.0)):
            home = pose[:2] + sgn * 0.119 * np.array([-np.sin(pose[2]), np.cos(pose[2])])
            assert np.linalg.norm(feet[side][:2] - home) < 0.12


def test_ik_recovers_from_a_straight_leg_warm_start(ik):
    """A warm start with a leg locked straight (a singularity) is re-solved from the nominal legs."""
    from omega0.embodiment import G1_BODY_JOINTS

    lf, rf = _feet()
    stuck = NOMINAL_POSTURE.copy()
    stuck[G1_BODY_JOINTS.index("right_hip_pitch_joint")] = ik.upper[G1_BODY_JOINTS.index("right_hip_pitch_joint")]
    stuck[G1_BODY_JOINTS.index("right_knee_joint")] = ik.lower[G1_BODY_JOINTS.index("right_knee_joint")]
    targets = IKTargets(0.75, lf, rf)
    assert ik._solve(targets, stuck).foot_error > 0.1  # the warm start alone does not get out
    assert ik.solve(targets, stuck).foot_error < 3e-3


def test_move_along_a_fast_base_path_is_slowed_to_walking_limits():
    planner = MotionPlanner([0.0, 0.0, 0.0])
    cfg = planner.config
    # Backwards and sideways 1 m around an arc with a quarter turn, asked for in 2 s.
    path = lambda a: np.array([-0.8 * np.sin(a * np.pi / 2), 0.8 * (1 - np.cos(a * np.pi / 2)), -a * np.pi / 2])  # noqa: E731
    need = planner.frames_for_base_path(path)
    assert need > 60
    frames = list(planner.move_along(60, {}, base_path=path))
    assert len(frames) == need
    v = np.array([f.target.base_velocity for f in frames])
    w = np.array([f.target.yaw_rate for f in frames])
    assert v[:, 0].max() <= cfg.max_speed * 1.05 and -v[:, 0].min() <= 0.6 * cfg.max_speed * 1.05
    assert np.abs(v[:, 1]).max() <= cfg.max_side_speed * 1.05 and np.abs(w).max() <= cfg.max_yaw_rate * 1.05
    np.testing.assert_allclose(planner.pose, path(1.0), atol=1e-6)


def test_a_carried_palm_keeps_its_orientation_relative_to_the_body_through_a_turn():
    """A palm posed by a full orientation (`rots`) and then carried turns with the body, and keeps its
    world orientation once it gets a world target again."""
    from omega0.data.rotations import axis_angle_to_matrix

    def _yaw_matrix(yaw):
        return axis_angle_to_matrix(np.array([0.0, 0.0, yaw]))

    planner = MotionPlanner([0.0, 0.0, 0.0])
    list(planner.move(palms={"left": np.array([0.30, 0.20, 0.85])}, frames=20))
    tilted = axis_angle_to_matrix(np.array([np.deg2rad(12.0), 0.0, 0.0])) @ planner.palm_rot_world("left")
    planner.rots["left"] = tilted
    list(planner.stand(10))
    np.testing.assert_allclose(planner.palm_rot_world("left"), tilted, atol=0.02)
    planner.carry("left")
    list(planner.walk_to([0.0, 0.0, np.pi / 2]))
    yaw = planner.corrected_pose()[2]
    assert abs(yaw - np.pi / 2) < 0.05
    np.testing.assert_allclose(planner.palm_rot_world("left"), _yaw_matrix(yaw) @ tilted, atol=0.03)
    here = planner.palm_world("left")
    list(planner.move(palms={"left": here}, frames=10))
    np.testing.assert_allclose(planner.palm_rot_world("left"), _yaw_matrix(yaw) @ tilted, atol=0.03)


def test_uncarry_puts_a_carried_palm_back_in_the_world_frame_where_it_is():
    """After `uncarry`, `palms[side]` is the palm's world position (not its heading-frame one), so a world
    correction can be added to it, and the palm does not move on the next frames."""
    planner = MotionPlanner([1.0, -0.5, 0.0])
    list(planner.move(palms={"left": np.array([1.30, -0.30, 0.85])}, frames=20))
    planner.carry("left")
    list(planner.walk_to([1.0, -0.5, np.pi / 2]))
    assert planner.palm_frame["left"] == "body"
    world = planner.palm_world("left")
    assert np.linalg.norm(planner.palms["left"] - world) > 0.5  # heading frame: far from the world point
    planner.uncarry("left")
    assert planner.palm_frame["left"] == "world"
    np.testing.assert_allclose(planner.palms["left"], world, atol=1e-9)
    list(planner.stand(10))
    np.testing.assert_allclose(planner.palm_world("left"), world, atol=0.01)
    planner.uncarry("left")  # a world palm is left as it is
    np.testing.assert_allclose(planner.palms["left"], world, atol=1e-9)
