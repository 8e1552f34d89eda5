import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from omega0.data.keys import IMAGE_EGO
from omega0.data.rotations import quat_to_rot6d
from omega0.embodiment import get_embodiment
from omega0.runtime.controllers import (
    MUJOCO_TO_ISAACLAB,
    SONIC_DEFAULT_ANGLES,
    SONIC_OBS_DIM,
    Controller,
    LatentResampler,
    SonicConfig,
    SonicOnnxController,
    SonicProprio,
    SonicRobotIO,
)
from omega0.runtime.executor import ExecutorConfig, RecedingHorizonExecutor
from omega0.runtime.loop import RobotLoop

from .conftest import FakeNormStats, ScriptedPolicy
from runtime_fixtures import ToyController


def make_decoder(path, offset: int, input_name="obs_dict", output_name="action", in_dim=SONIC_OBS_DIM):
    """A decoder with SONIC's signature whose output is obs_dict[offset:offset+29]."""
    W = np.zeros((in_dim, 29), np.float32)
    W[np.arange(offset, offset + 29), np.arange(29)] = 1.0
    graph = helper.make_graph(
        [helper.make_node("MatMul", [input_name, "W"], [output_name])],
        "sonic_decoder_standin",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, [1, in_dim])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, [1, 29])],
        [numpy_helper.from_array(W, "W")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


class FakeRobot:
    """Joints move halfway to their target each 50 Hz tick; a tilted, slowly turning IMU."""

    def __init__(self, n_hand=12):
        self.q = SONIC_DEFAULT_ANGLES.copy() + 0.01 * np.arange(29)
        self.dq = np.zeros(29)
        self.quat = np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0])  # 0.2 rad roll
        self.hand = np.zeros(n_hand)
        self.commands = []
        self.reads = 0

    def read(self):
        self.reads += 1
        return SonicProprio(self.q.copy(), self.dq.copy(), np.array([0.0, 0.0, 0.3]), self.quat.copy(),
                            self.hand.copy())

    def command(self, joint_targets, hand):
        self.commands.append((np.array(joint_targets), np.array(hand)))
        new_q = self.q + 0.5 * (joint_targets - self.q)
        self.dq = (new_q - self.q) * 50.0
        self.q = new_q


def test_resampler_30_to_50hz():
    r = LatentResampler(30, 50, "linear")
    counts, values = [], []
    for n in range(6):
        ticks = r.push(np.full(2, float(n)))
        counts.append(len(ticks))
        values += [t[0] for t in ticks]
    assert counts == [2, 2, 1, 2, 2, 1]  # 10 ticks per 6 steps = 50 Hz
    # linear in time between anchors a_n = (n+1)/30 - 1/50 (then held): exact values
    np.testing.assert_allclose(values[:5], [0.0, 0.0, 0.8, 1.0, 2.0], atol=1e-9)
    assert np.all(np.diff(values) >= 0)
    h = LatentResampler(30, 50, "hold")
    assert [t[0] for t in h.push(np.ones(1))] == [1.0, 1.0]


def test_sonic_adapter_feeds_resampled_tokens(tmp_path):
    path = make_decoder(tmp_path / "model_decoder.onnx", offset=0)  # action = token[:29]
    robot = FakeRobot()
    ctrl = SonicOnnxController(path, robot, SonicConfig(resample="hold"))
    assert isinstance(ctrl, Controller) and isinstance(robot, SonicRobotIO)
    state = ctrl.reset()
    emb = get_embodiment("g1_inspire")
    assert state.shape == (emb.state_dim,)
    np.testing.assert_allclose(state[-6:], quat_to_rot6d(robot.quat), atol=1e-6)
    for n in range(3):
        latent = np.full(64, 0.1 * (n + 1))
        state = ctrl.step(latent, np.array([0.2, 1.5]))
    assert ctrl.ticks == 5 and len(robot.commands) == 5
    # targets = default + action[isaaclab_to_mujoco] * scale, action = the token of that tick
    tokens = [0.1, 0.1, 0.2, 0.2, 0.3]
    for (targets, hand), tok in zip(robot.commands, tokens, strict=False):
        action = (targets - ctrl._default) / ctrl._scale
        np.testing.assert_allclose(action, tok, atol=1e-5)
        np.testing.assert_array_equal(hand, [0.2, 1.0])  # clipped to [0, 1]
    np.testing.assert_allclose(state[:29], robot.q, atol=1e-6)


def test_sonic_adapter_joint_history_layout(tmp_path):
    newest_q = 94 + 9 * 29  # newest frame of his_body_joint_positions (oldest first)
    path = make_decoder(tmp_path / "dec.onnx", offset=newest_q)
    robot = FakeRobot()
    ctrl = SonicOnnxController(path, robot)
    ctrl.reset()
    q_before = robot.q.copy()
    ctrl.step(np.zeros(64), np.zeros(2))
    targets, _ = robot.commands[0]
    action_il = ((targets - ctrl._default) / ctrl._scale)[MUJOCO_TO_ISAACLAB]  # back to IsaacLab order
    # the decoder saw q - default in IsaacLab order
    np.testing.assert_allclose(action_il, (q_before - SONIC_DEFAULT_ANGLES)[MUJOCO_TO_ISAACLAB], atol=1e-5)
    assert np.array_equal(np.sort(MUJOCO_TO_ISAACLAB), np.arange(29))


def test_sonic_adapter_gravity_and_last_actions(tmp_path):
    path = make_decoder(tmp_path / "dec.onnx", offset=964 - 29 + 3)  # last_actions newest[3:] + gravity[0:3]
    robot = FakeRobot()
    ctrl = SonicOnnxController(path, robot)
    ctrl.reset()
    ctrl.step(np.zeros(64), np.zeros(2))
    targets, _ = robot.commands[0]
    action_il = ((targets - ctrl._default) / ctrl._scale)[MUJOCO_TO_ISAACLAB]
    # oldest gravity frame (filled at reset from the IMU): roll 0.2 rad -> g_body = (0, -sin, -cos)
    np.testing.assert_allclose(action_il[26:29], [0.0, -np.sin(0.2), -np.cos(0.2)], atol=1e-5)
    np.testing.assert_allclose(action_il[:26], 0.0, atol=1e-6)  # last actions were zero at reset


def test_from_release_finds_the_decoder(tmp_path):
    release = tmp_path / "gear_sonic_deploy" / "policy" / "release"
    release.mkdir(parents=True)
    make_decoder(release / "model_decoder.onnx", 0)
    assert SonicOnnxController.from_release(tmp_path / "gear_sonic_deploy", FakeRobot()).ticks == 0
    assert SonicOnnxController.from_release(tmp_path, FakeRobot()).session is not None
    with pytest.raises(FileNotFoundError, match="policy/release"):
        SonicOnnxController.from_release(tmp_path / "nowhere", FakeRobot())


def test_sonic_adapter_rejects_wrong_signature(tmp_path):
    with pytest.raises(FileNotFoundError, match="model_decoder.onnx"):
        SonicOnnxController(tmp_path / "missing.onnx", FakeRobot())
    with pytest.raises(ValueError, match="obs_dict"):
        SonicOnnxController(make_decoder(tmp_path / "a.onnx", 0, input_name="x"), FakeRobot())
    with pytest.raises(ValueError, match="994"):
        SonicOnnxController(make_decoder(tmp_path / "b.onnx", 0, in_dim=500), FakeRobot())


def test_robot_loop_drives_executor_and_controller(norm_stats):
    ctrl = ToyController()
    ex = RecedingHorizonExecutor(ScriptedPolicy(norm_stats=norm_stats), ExecutorConfig(prefix=2), seed=0)
    loop = RobotLoop(ex, ctrl, observe=lambda s: {IMAGE_EGO: np.zeros((8, 8, 3), np.uint8)}, realtime=True,
                     record_actions=True)
    stats = loop.run("t", max_steps=12)
    assert stats.steps == 12 and ctrl.steps == 12 and stats.stopped is None
    assert len(ex.updates) == 2
    assert len(stats.step_s) == 12
    with pytest.raises(ValueError, match="Hz"):
        RobotLoop(RecedingHorizonExecutor(ScriptedPolicy(), ExecutorConfig(fps=50)), ctrl, observe=dict)


def test_robot_loop_stops_on_safety(norm_stats):
    policy = ScriptedPolicy(norm_stats=norm_stats)
    policy.poison[0] = (0, float("nan"))
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(prefix=0, overlap=0))
    stats = RobotLoop(ex, ToyController(), observe=lambda s: {IMAGE_EGO: np.zeros((8, 8, 3), np.uint8)},
                      realtime=False).run("t", 10)
    assert stats.steps == 0 and "no valid command" in stats.stopped



def test_executor_drives_sonic_adapter_in_robot_loop(tmp_path):
    ctrl = SonicOnnxController(make_decoder(tmp_path / "dec.onnx", offset=0), FakeRobot(),
                               SonicConfig(embodiment="g1_inspire"))
    with pytest.raises(ValueError, match="embodiment"):
        RobotLoop(RecedingHorizonExecutor(ScriptedPolicy()), ctrl, observe=dict)  # a g1_dex3 policy
    policy = ScriptedPolicy(norm_stats=FakeNormStats(embodiment="g1_inspire"))
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(prefix=2), seed=0)
    stats = RobotLoop(ex, ctrl, observe=lambda s: {IMAGE_EGO: np.zeros((8, 8, 3), np.uint8)}, realtime=False,
                      record_actions=True).run("t", max_steps=12)
    assert stats.steps == 12 and ctrl.ticks == 20  # 12 steps at 30 Hz = 20 decoder ticks at 50 Hz
    assert len(ctrl.robot.commands) == 20
    # the last decoder tick saw the last latent (the ramp is linear, so the interpolation ends on it)
    targets, _ = ctrl.robot.commands[-1]
    np.testing.assert_allclose((targets - ctrl._default) / ctrl._scale, stats.actions[-1][:29], atol=1e-4)
