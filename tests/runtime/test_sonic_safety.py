"""The in-process SONIC path on its own 50 Hz thread: ramp, gains, hold, timeout, damping, bound.

Every test drives `ctrl.loop.tick()` itself under a fake clock (no thread, no wall clock).
Expected gains and fallbacks are SONIC's, written here from its released sources
(NVlabs/GR00T-WholeBodyControl, gear_sonic_deploy/src/g1/g1_deploy_onnx_ref/):
- include/policy_parameters.hpp: kps[i] = stiffness of joint i's motor, kds[i] = its damping,
  stiffness = armature * w^2, damping = 2 * 2.0 * armature * w, w = 10 Hz * 2π, and the ankles and
  waist roll/pitch at 2x the 5020's values;
- src/g1_deploy_onnx_ref.cpp: InitControl ramps q_target = q*(1-r) + default*r, r = t / 3.0 s;
  CreateDampingCommand writes kp 0, kd 8, q = dq = tau = 0; TOKEN_TIMEOUT_MS = 200.
"""

import logging

import numpy as np
import pytest

from omega0.runtime.controllers import SONIC_DEFAULT_ANGLES, SonicConfig, SonicOnnxController
from omega0.runtime.safety import SafetyStop
from omega0.runtime.sonic_safety import MotorCommand

from .test_controllers import FakeRobot, make_decoder
from runtime_fixtures import FakeClock

W = 10 * 2.0 * 3.1415926535
ARM = {"5020": 0.003609725, "7520_14": 0.010177520, "7520_22": 0.025101925, "4010": 0.00425}
# (motor, multiplier) per MuJoCo joint, as kps / kds list them
MOTORS = ([("7520_22", 1), ("7520_22", 1), ("7520_14", 1), ("7520_22", 1), ("5020", 2), ("5020", 2)] * 2
          + [("7520_14", 1), ("5020", 2), ("5020", 2)]
          + [("5020", 1)] * 5 + [("4010", 1)] * 2 + [("5020", 1)] * 5 + [("4010", 1)] * 2)
KPS = np.array([m * ARM[a] * W * W for a, m in MOTORS])
KDS = np.array([m * 2.0 * 2.0 * ARM[a] * W for a, m in MOTORS])


class MotorRobot(FakeRobot):
    """FakeRobot that also takes SONIC-style motor commands (position targets with gains)."""

    def __init__(self):
        super().__init__()
        self.writes: list[MotorCommand] = []

    def write(self, cmd):
        self.writes.append(cmd)
        if not cmd.damping:
            self.q = self.q + 0.5 * (np.asarray(cmd.q) - self.q)


def make(tmp_path, offset=0, **cfg):
    robot, clock = MotorRobot(), FakeClock()
    cfg = {"decoder_thread": True, "token_timeout_s": 0.5, "resample": "hold", **cfg}
    ctrl = SonicOnnxController(make_decoder(tmp_path / "dec.onnx", offset=offset), robot, SonicConfig(**cfg),
                               clock=clock)
    ctrl.reset()
    return ctrl, robot, clock


def tick(ctrl, clock, n=1):
    for _ in range(n):
        clock.t += 0.02
        ctrl.loop.tick()


def finish_ramp(ctrl, clock):
    tick(ctrl, clock, 150)
    assert ctrl.loop.phase == "run"


def test_gains_are_sonics_table():
    cfg = SonicConfig()
    np.testing.assert_allclose(cfg.kp, KPS, rtol=1e-6)
    np.testing.assert_allclose(cfg.kd, KDS, rtol=1e-6)
    assert cfg.kp[4] == pytest.approx(2 * cfg.kp[15]) and cfg.kp[13] == pytest.approx(2 * cfg.kp[15])


def test_ramp_to_default_over_3s_with_sonic_gains(tmp_path):
    ctrl, robot, clock = make(tmp_path)
    q0 = robot.q.copy()
    tick(ctrl, clock, 75)  # 1.5 s: halfway
    half = robot.writes[74]
    np.testing.assert_allclose(half.q, 0.5 * q0 + 0.5 * SONIC_DEFAULT_ANGLES, atol=1e-9)
    np.testing.assert_allclose(half.kp, KPS, rtol=1e-6)
    np.testing.assert_allclose(half.kd, KDS, rtol=1e-6)
    assert ctrl.loop.phase == "ramp"
    tick(ctrl, clock, 75)
    np.testing.assert_allclose(robot.writes[149].q, SONIC_DEFAULT_ANGLES, atol=1e-9)
    assert ctrl.loop.phase == "run"
    ctrl.step(np.zeros(64), np.zeros(2))
    tick(ctrl, clock)
    np.testing.assert_allclose(robot.writes[-1].kp, KPS, rtol=1e-6)


def test_decoder_runs_on_its_own_ticks_and_holds_the_last_token_then_warns(tmp_path, caplog):
    ctrl, robot, clock = make(tmp_path, offset=0)  # action = token[:29]
    finish_ramp(ctrl, clock)
    z = np.zeros(64)
    z[:29] = 0.5
    ctrl.step(z, np.zeros(2))  # one 30 Hz step: 2 ticks in "hold"
    tick(ctrl, clock, 2)
    decoded = robot.writes[-1].q
    np.testing.assert_allclose(decoded, SONIC_DEFAULT_ANGLES + 0.5 * ctrl._scale, atol=1e-6)
    with caplog.at_level(logging.WARNING, logger="omega0.runtime.sonic_safety"):
        tick(ctrl, clock, 5)  # 100 ms without a new token: held, no warning yet
        assert not [r for r in caplog.records if "no new SONIC token" in r.getMessage()]
        tick(ctrl, clock, 6)  # past 200 ms
    assert [r for r in caplog.records if "no new SONIC token" in r.getMessage()]
    np.testing.assert_allclose(robot.writes[-1].q, decoded, atol=1e-6)  # the same token, the robot has settled
    assert ctrl.loop.phase == "run" and not robot.writes[-1].damping


def test_timeout_gives_damping_and_step_stops(tmp_path):
    ctrl, robot, clock = make(tmp_path)
    finish_ramp(ctrl, clock)
    ctrl.step(np.zeros(64), np.zeros(2))
    tick(ctrl, clock, 2)
    tick(ctrl, clock, 26)  # 0.52 s > token_timeout_s = 0.5 without a token
    last = robot.writes[-1]
    assert last.damping and ctrl.loop.phase == "damp"
    np.testing.assert_array_equal(last.kp, 0.0)
    np.testing.assert_array_equal(last.kd, 8.0)
    np.testing.assert_array_equal(last.q, 0.0)
    with pytest.raises(SafetyStop, match="damping"):
        ctrl.step(np.zeros(64), np.zeros(2))
    n = len(robot.writes)
    tick(ctrl, clock, 3)  # never leaves damping
    assert all(c.damping for c in robot.writes[n:])


def test_exception_in_a_tick_gives_damping(tmp_path):
    ctrl, robot, clock = make(tmp_path)
    finish_ramp(ctrl, clock)
    ctrl.step(np.zeros(64), np.zeros(2))

    def broken(*a):
        raise RuntimeError("sensor bus")

    ctrl.loop.decode = broken
    tick(ctrl, clock)
    assert robot.writes[-1].damping and "sensor bus" in ctrl.loop.reason


def test_close_gives_damping(tmp_path):
    ctrl, robot, clock = make(tmp_path)
    tick(ctrl, clock, 10)  # even during the ramp
    ctrl.close("operator stop")
    assert robot.writes[-1].damping and ctrl.loop.reason == "operator stop"


def test_token_beyond_1_25_is_refused(tmp_path):
    ctrl, robot, clock = make(tmp_path, offset=0)
    finish_ramp(ctrl, clock)
    ok = np.zeros(64)
    ok[:29] = 0.2
    ctrl.step(ok, np.zeros(2))
    tick(ctrl, clock, 2)
    held = robot.writes[-1].q
    bad = np.zeros(64)
    bad[:29] = 0.9
    bad[40] = 1.3
    ctrl.step(bad, np.zeros(2))
    assert ctrl.feed.refused == 1
    tick(ctrl, clock, 2)
    np.testing.assert_allclose(robot.writes[-1].q, held, atol=1e-6)


def test_inline_path_refuses_the_bound_too(tmp_path):
    robot = FakeRobot()
    ctrl = SonicOnnxController(make_decoder(tmp_path / "dec.onnx", offset=0), robot, SonicConfig(resample="hold"))
    ctrl.reset()
    ok = np.zeros(64)
    ok[:29] = 0.2
    ctrl.step(ok, np.zeros(2))
    first = robot.commands[-1][0]
    bad = ok.copy()
    bad[0] = -1.4
    ctrl.step(bad, np.zeros(2))
    np.testing.assert_allclose(robot.commands[-1][0], first, atol=1e-6)  # the last accepted token again


def test_thread_needs_a_robot_that_takes_gains(tmp_path):
    with pytest.raises(ValueError, match="write"):
        SonicOnnxController(make_decoder(tmp_path / "dec.onnx", 0), FakeRobot(), SonicConfig(decoder_thread=True))
