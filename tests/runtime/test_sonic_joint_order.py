"""The SONIC adapter's joint order against SONIC's own released definition, not omega0's tables.

Source: NVlabs/GR00T-WholeBodyControl, gear_sonic_deploy/src/g1/g1_deploy_onnx_ref/
- include/policy_parameters.hpp: the two index tables and default_angles (copied below as data);
- src/g1_deploy_onnx_ref.cpp: the observation
      body_q[i]  = q[mujoco_to_isaaclab[i]] - default_angles[mujoco_to_isaaclab[i]]
      body_dq[i] = dq[mujoco_to_isaaclab[i]]
  and the targets
      q_target[i] = default_angles[i] + action[isaaclab_to_mujoco[i]] * g1_action_scale[i]
  written below as the same loops.
"""

import numpy as np

from omega0.runtime.controllers import SONIC_ACTION_SCALE, SonicOnnxController

from .test_controllers import FakeRobot, make_decoder

# policy_parameters.hpp, verbatim
SONIC_ISAACLAB_TO_MUJOCO = [0, 3, 6, 9, 13, 17, 1, 4, 7, 10, 14, 18, 2, 5, 8,
                            11, 15, 19, 21, 23, 25, 27, 12, 16, 20, 22, 24, 26, 28]
SONIC_MUJOCO_TO_ISAACLAB = [0, 6, 12, 1, 7, 13, 2, 8, 14, 3, 9, 15, 22, 4, 10,
                            16, 23, 5, 11, 17, 24, 18, 25, 19, 26, 20, 27, 21, 28]
SONIC_DEFAULT = [-0.312, 0.0, 0.0, 0.669, -0.363, 0.0, -0.312, 0.0, 0.0, 0.669, -0.363, 0.0, 0.0, 0.0, 0.0,
                 0.2, 0.2, 0.0, 0.6, 0.0, 0.0, 0.0, 0.2, -0.2, 0.0, 0.6, 0.0, 0.0, 0.0]
NEWEST_Q = 64 + 30 + 9 * 29  # newest frame of his_body_joint_positions (time-major, oldest first)
NEWEST_DQ = 64 + 30 + 290 + 9 * 29


def sonic_observation_q(q, dq):
    body_q, body_dq = [0.0] * 29, [0.0] * 29
    for i in range(29):
        body_q[i] = q[SONIC_MUJOCO_TO_ISAACLAB[i]] - SONIC_DEFAULT[SONIC_MUJOCO_TO_ISAACLAB[i]]
        body_dq[i] = dq[SONIC_MUJOCO_TO_ISAACLAB[i]]
    return np.array(body_q), np.array(body_dq)


def sonic_targets(action):
    return np.array([SONIC_DEFAULT[i] + action[SONIC_ISAACLAB_TO_MUJOCO[i]] * SONIC_ACTION_SCALE[i]
                     for i in range(29)])


def _robot_where_every_joint_differs():
    robot = FakeRobot()
    robot.q = np.asarray(SONIC_DEFAULT) + 0.013 * (np.arange(29) + 1) * (-1) ** np.arange(29)
    robot.dq = 0.1 * np.arange(29) + 0.05
    return robot


def test_sonic_tables_are_inverse_permutations():
    assert np.array_equal(np.asarray(SONIC_MUJOCO_TO_ISAACLAB)[SONIC_ISAACLAB_TO_MUJOCO], np.arange(29))


class RecordingSession:
    """Wraps the ONNX session and keeps every observation the decoder was fed."""

    def __init__(self, session):
        self.session, self.inputs = session, []

    def run(self, outputs, feeds):
        self.inputs.append(next(iter(feeds.values())).copy())
        return self.session.run(outputs, feeds)


def test_observation_follows_sonic(tmp_path):
    robot = _robot_where_every_joint_differs()
    ctrl = SonicOnnxController(make_decoder(tmp_path / "dec.onnx", offset=0), robot)
    ctrl.session = RecordingSession(ctrl.session)
    ctrl.reset()
    q, dq = robot.q.copy(), robot.dq.copy()
    ctrl.step(np.zeros(64), np.zeros(2))
    obs = ctrl.session.inputs[0][0]
    want_q, want_dq = sonic_observation_q(q, dq)
    np.testing.assert_allclose(obs[NEWEST_Q:NEWEST_Q + 29], want_q, atol=1e-6)
    np.testing.assert_allclose(obs[NEWEST_DQ:NEWEST_DQ + 29], want_dq, atol=1e-5)
    np.testing.assert_allclose(ctrl._default, SONIC_DEFAULT)


def test_targets_follow_sonic(tmp_path):
    # a decoder whose action is the token's first 29 entries, all different
    robot = _robot_where_every_joint_differs()
    ctrl = SonicOnnxController(make_decoder(tmp_path / "dec.onnx", offset=0), robot)
    ctrl.reset()
    action = 0.01 * (np.arange(64) + 1)
    np.testing.assert_allclose(ctrl.joint_targets(action[:29]), sonic_targets(action[:29]), atol=1e-12)
    # the hip pitch of MuJoCo joint 1 (left hip roll) comes from IsaacLab slot 3, not slot 6
    assert SONIC_ISAACLAB_TO_MUJOCO[1] == 3
