"""Low-level controllers: what turns a 64-D latent + 2 hand commands into robot motion.

`Controller` is the one interface (the simulator's `SimLatentController` implements it
structurally, without importing this module). `SonicOnnxController` runs SONIC's released
decoder (`model_decoder.onnx` of NVlabs GR00T-WholeBodyControl, `gear_sonic_deploy/policy/
release/`) with onnxruntime. Its published signature, which this adapter is built around:

    input  "obs_dict"  float32 [1, 994] = concat of, oldest frame first, 10 frames at 50 Hz:
           token_state (64)                              the motion latent (our 64-D action)
           his_base_angular_velocity_10frame_step1 (30)  IMU gyro, body frame, rad/s
           his_body_joint_positions_10frame_step1 (290)  q - default_angles, IsaacLab order
           his_body_joint_velocities_10frame_step1 (290) dq, IsaacLab order
           his_last_actions_10frame_step1 (290)          previous raw decoder outputs
           his_gravity_dir_10frame_step1 (30)            gravity in the body frame
    output "action"    float32 [1, 29]  normalized joint actions, IsaacLab order;
           q_target[mujoco j] = default_angles[j] + action[mujoco_to_isaaclab[j]] * action_scale[j]

The decoder runs at 50 Hz; the policy emits latents at 30 Hz. `LatentResampler` turns
each 30 Hz step into its 50 Hz ticks (2, 2, 1, 2, 2, 1, ...) and either interpolates
linearly in time from the previous latent to the new one ("linear": the new latent is
reached one decoder tick before its policy step ends, so at most 1/30 - 1/50 s = 13 ms
behind a hold; ticks after that hold it) or holds the new latent for the step ("hold").
SONIC's own tokens are FSQ-quantized; interpolated values lie between levels, which the
decoder accepts as floats.

Two ways to run the decoder:

- inline (`SonicConfig.decoder_thread=False`, the default; simulation and tests): `step()` runs
  the step's 50 Hz ticks itself and commands `robot.command(q_target, hand)`;
- on its own 50 Hz thread (`decoder_thread=True`, a robot): `step()` only hands the latent to a
  `TokenFeed`, and `SonicDecoderLoop` (omega0.runtime.sonic_safety) ramps to the default pose
  over 3 s, decodes the latest token every tick, sends SONIC's kp/kd with each target
  (`robot.write(MotorCommand)`), holds the last token and warns after 200 ms without a new
  one, and falls back to a damping-only command after `token_timeout_s`, on `close()`, or on
  any exception in a tick. A latent with |z| > 1.25 (SONIC's bound) is refused either way.

To run on a robot, download the release (huggingface `nvidia/GEAR-SONIC`, or
`download_from_hf.py` in GR00T-WholeBodyControl) and pass
`SonicOnnxController(".../gear_sonic_deploy/policy/release/model_decoder.onnx", robot=...)`
(or `SonicOnnxController.from_release(".../gear_sonic_deploy", robot)`) with a
`SonicRobotIO` for your robot's SDK (read 50 Hz proprioception, write joint targets
and hand commands). No weights are shipped with omega0.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from omega0.data.rotations import quat_to_matrix, quat_to_rot6d
from omega0.embodiment import HAND_COMMAND_DIM, LATENT_DIM, get_embodiment
from omega0.runtime.safety import SafetyStop
from omega0.runtime.sonic_safety import (  # noqa: F401 (LatentResampler re-exported)
    SONIC_KD,
    SONIC_KP,
    SONIC_RAMP_S,
    SONIC_TOKEN_BOUND,
    FeedConfig,
    LatentResampler,
    MotorCommand,
    SonicDecoderLoop,
    TokenFeed,
)

logger = logging.getLogger(__name__)


@runtime_checkable
class Controller(Protocol):
    """reset(initial_state=None) -> state (S,); step(latent (64,), hand (2,)) -> state (S,)."""

    fps: float
    embodiment: str

    def reset(self, initial_state: np.ndarray | None = None) -> np.ndarray: ...

    def step(self, latent: np.ndarray, hand: np.ndarray) -> np.ndarray: ...


# --------------------------------------------------------------------------- SONIC constants
# From the GEAR-SONIC deployment (policy_parameters.hpp / deployment guide), MuJoCo joint order.
SONIC_NUM_JOINTS = 29
SONIC_HISTORY = 10
SONIC_FPS = 50.0
SONIC_OBS_LAYOUT: tuple[tuple[str, int], ...] = (
    ("token_state", LATENT_DIM),
    ("his_base_angular_velocity_10frame_step1", SONIC_HISTORY * 3),
    ("his_body_joint_positions_10frame_step1", SONIC_HISTORY * SONIC_NUM_JOINTS),
    ("his_body_joint_velocities_10frame_step1", SONIC_HISTORY * SONIC_NUM_JOINTS),
    ("his_last_actions_10frame_step1", SONIC_HISTORY * SONIC_NUM_JOINTS),
    ("his_gravity_dir_10frame_step1", SONIC_HISTORY * 3),
)
SONIC_OBS_DIM = sum(n for _, n in SONIC_OBS_LAYOUT)  # 994
# SONIC's names (policy_parameters.hpp): MUJOCO_TO_ISAACLAB[i] is the MuJoCo index of IsaacLab joint i
# ("isaaclab order in mujoco index"), ISAACLAB_TO_MUJOCO[j] the IsaacLab index of MuJoCo joint j. So a
# MuJoCo-order vector v reads in IsaacLab order as v[MUJOCO_TO_ISAACLAB], and an IsaacLab-order vector a
# in MuJoCo order as a[ISAACLAB_TO_MUJOCO] (g1_deploy_onnx_ref.cpp: body_q and q_target).
MUJOCO_TO_ISAACLAB = np.array(
    [0, 6, 12, 1, 7, 13, 2, 8, 14, 3, 9, 15, 22, 4, 10, 16, 23, 5, 11, 17, 24, 18, 25, 19, 26, 20, 27, 21, 28]
)
ISAACLAB_TO_MUJOCO = np.argsort(MUJOCO_TO_ISAACLAB)  # the inverse permutation
SONIC_DEFAULT_ANGLES = np.array(
    [-0.312, 0.0, 0.0, 0.669, -0.363, 0.0] * 2 + [0.0, 0.0, 0.0]
    + [0.2, 0.2, 0.0, 0.6, 0.0, 0.0, 0.0] + [0.2, -0.2, 0.0, 0.6, 0.0, 0.0, 0.0],
    dtype=np.float64,
)


def _sonic_action_scale() -> np.ndarray:
    """0.25 * effort_limit / stiffness per joint, stiffness = armature * (2π·10 Hz)^2."""
    armature = {"5020": 0.003609725, "7520_14": 0.010177520, "7520_22": 0.025101925, "4010": 0.00425}
    effort = {"5020": 25.0, "7520_14": 88.0, "7520_22": 139.0, "4010": 5.0}
    leg = ["7520_22", "7520_22", "7520_14", "7520_22", "5020", "5020"]
    arm = ["5020", "5020", "5020", "5020", "5020", "4010", "4010"]
    motors = leg + leg + ["7520_14", "5020", "5020"] + arm + arm
    w = 10.0 * 2.0 * np.pi
    return np.array([0.25 * effort[m] / (armature[m] * w * w) for m in motors])


SONIC_ACTION_SCALE = _sonic_action_scale()


@dataclass(frozen=True)
class SonicConfig:
    policy_fps: float = 30.0
    decoder_fps: float = SONIC_FPS
    resample: str = "linear"  # "linear" | "hold"
    input_name: str = "obs_dict"
    output_name: str = "action"
    embodiment: str = "g1_inspire"  # the paper's robot: G1 with Inspire hands
    realtime: bool = False  # pace decoder ticks to the wall clock (a robot); False for tests/sim
    providers: tuple[str, ...] = ("CPUExecutionProvider",)
    default_angles: tuple[float, ...] = tuple(SONIC_DEFAULT_ANGLES.tolist())
    action_scale: tuple[float, ...] = tuple(SONIC_ACTION_SCALE.tolist())
    # the robot path: the decoder on its own thread (see the module docstring)
    decoder_thread: bool = False
    token_timeout_s: float = 1.0  # no new token this long: damping-only
    ramp_s: float = SONIC_RAMP_S  # ramp to the default pose before the decoder takes over
    token_bound: float = SONIC_TOKEN_BOUND
    kp: tuple[float, ...] = tuple(SONIC_KP.tolist())  # SONIC's gains (policy_parameters.hpp)
    kd: tuple[float, ...] = tuple(SONIC_KD.tolist())

    def __post_init__(self) -> None:
        if self.resample not in ("linear", "hold"):
            raise ValueError(f"SonicConfig.resample must be 'linear' or 'hold', got {self.resample!r}")
        if not (self.policy_fps > 0 and self.decoder_fps >= self.policy_fps):
            raise ValueError(
                f"SonicConfig needs 0 < policy_fps <= decoder_fps, got {self.policy_fps} and {self.decoder_fps}"
            )
        if len(self.default_angles) != SONIC_NUM_JOINTS or len(self.action_scale) != SONIC_NUM_JOINTS:
            raise ValueError(f"SonicConfig.default_angles and action_scale need {SONIC_NUM_JOINTS} values")
        if len(self.kp) != SONIC_NUM_JOINTS or len(self.kd) != SONIC_NUM_JOINTS:
            raise ValueError(f"SonicConfig.kp and kd need {SONIC_NUM_JOINTS} values")
        if not self.token_timeout_s > 0.2:
            raise ValueError(f"SonicConfig.token_timeout_s must exceed SONIC's 0.2 s warning, got "
                             f"{self.token_timeout_s}")
        if self.ramp_s < 0:
            raise ValueError(f"SonicConfig.ramp_s must be >= 0, got {self.ramp_s}")

    def feed_config(self) -> FeedConfig:
        return FeedConfig(policy_fps=self.policy_fps, decoder_fps=self.decoder_fps, resample=self.resample,
                          token_bound=self.token_bound, timeout_s=self.token_timeout_s)


@dataclass
class SonicProprio:
    """One 50 Hz proprioception read (MuJoCo joint order)."""

    joint_pos: np.ndarray  # (29,) rad
    joint_vel: np.ndarray  # (29,) rad/s
    base_ang_vel: np.ndarray  # (3,) body frame, rad/s
    base_quat: np.ndarray  # (4,) w, x, y, z (IMU orientation of the torso/pelvis)
    hand_pos: np.ndarray = field(default_factory=lambda: np.zeros(0))  # embodiment hand joints


@runtime_checkable
class SonicRobotIO(Protocol):
    """The robot side of the SONIC adapter (wrap the robot's SDK in this)."""

    def read(self) -> SonicProprio: ...

    def command(self, joint_targets: np.ndarray, hand: np.ndarray) -> None: ...


@runtime_checkable
class SonicMotorIO(Protocol):
    """The robot side of the threaded path: position targets with their own gains (damping too)."""

    def read(self) -> SonicProprio: ...

    def write(self, command: MotorCommand) -> None: ...


def quat_rotate_inverse(q_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Express world vector v in the body frame of rotation q (w, x, y, z)."""
    return np.asarray(quat_to_matrix(np.asarray(q_wxyz, dtype=np.float64))).T @ v


def _torso_rot6d(q_wxyz: np.ndarray) -> np.ndarray:
    """The embodiment state's 6-D torso rotation, in the data package's convention."""
    return np.asarray(quat_to_rot6d(np.asarray(q_wxyz, dtype=np.float64)), dtype=np.float32).reshape(6)


class SonicOnnxController:
    """Controller contract over SONIC's ONNX decoder and a robot (`SonicRobotIO`)."""

    def __init__(self, decoder_path: str | Path, robot: SonicRobotIO, config: SonicConfig | None = None,
                 clock=time.monotonic) -> None:
        import onnxruntime as ort  # lazy: onnxruntime only for ONNX policies

        self.config = config or SonicConfig()
        if self.config.decoder_thread and not callable(getattr(robot, "write", None)):
            raise ValueError("SonicConfig.decoder_thread needs a robot with write(MotorCommand) (SonicMotorIO): "
                             "SONIC's kp/kd and the damping-only fallback cannot be sent through command()")
        path = Path(decoder_path)
        if not path.is_file():
            raise FileNotFoundError(
                f"SONIC decoder {path} not found; point decoder_path at "
                "gear_sonic_deploy/policy/release/model_decoder.onnx from the GEAR-SONIC release"
            )
        self.session = ort.InferenceSession(str(path), providers=list(self.config.providers))
        self._check_signature(path)
        self.robot = robot
        self.fps = self.config.policy_fps
        self.embodiment = self.config.embodiment
        self._emb = get_embodiment(self.embodiment)
        self._default = np.asarray(self.config.default_angles)
        self._scale = np.asarray(self.config.action_scale)
        self.resampler = LatentResampler(self.config.policy_fps, self.config.decoder_fps, self.config.resample)
        self.ticks = 0
        self._hist: dict[str, np.ndarray] = {}
        self.clock = clock
        self.feed: TokenFeed | None = None
        self.loop: SonicDecoderLoop | None = None
        self._last_latent: np.ndarray | None = None
        self._lock = threading.Lock()  # the histories: the decoder thread vs reset()

    @classmethod
    def from_release(cls, release_dir: str | Path, robot: SonicRobotIO,
                     config: SonicConfig | None = None) -> SonicOnnxController:
        """Find model_decoder.onnx in a GEAR-SONIC release (the gear_sonic_deploy folder or any
        folder above policy/release/)."""
        root = Path(release_dir)
        for cand in (root / "model_decoder.onnx", root / "policy" / "release" / "model_decoder.onnx",
                     root / "gear_sonic_deploy" / "policy" / "release" / "model_decoder.onnx"):
            if cand.is_file():
                return cls(cand, robot, config)
        raise FileNotFoundError(f"{root}: no model_decoder.onnx here or under policy/release/ "
                                "(download the GEAR-SONIC release first)")

    def _check_signature(self, path: Path) -> None:
        inputs = {i.name: i for i in self.session.get_inputs()}
        outputs = {o.name: o for o in self.session.get_outputs()}
        name_in, name_out = self.config.input_name, self.config.output_name
        if name_in not in inputs or name_out not in outputs:
            raise ValueError(
                f"{path}: expected input {name_in!r} and output {name_out!r}, "
                f"found inputs {sorted(inputs)} and outputs {sorted(outputs)}"
            )
        in_dim, out_dim = inputs[name_in].shape[-1], outputs[name_out].shape[-1]
        if in_dim != SONIC_OBS_DIM or out_dim != SONIC_NUM_JOINTS:
            raise ValueError(
                f"{path}: decoder signature {name_in}[..., {in_dim}] -> {name_out}[..., {out_dim}], "
                f"expected [..., {SONIC_OBS_DIM}] -> [..., {SONIC_NUM_JOINTS}]"
            )

    # ------------------------------------------------------------------ Controller
    def reset(self, initial_state: np.ndarray | None = None) -> np.ndarray:
        """Fill the histories with the robot's actual current state (never zeros)."""
        if initial_state is not None:
            logger.info("SonicOnnxController.reset: a real robot starts where it is; initial_state ignored")
        self.close()
        p = self.robot.read()
        frame = self._frame(p)
        self._hist = {k: np.tile(v, (SONIC_HISTORY, 1)) for k, v in frame.items()}  # (10, n) oldest first
        self._hist["last_action"] = np.zeros((SONIC_HISTORY, SONIC_NUM_JOINTS))
        self.resampler.reset()
        self.ticks = 0
        self._next_tick_time = time.perf_counter()
        self._last_latent = None
        if self.config.decoder_thread:
            cfg = self.config
            self.feed = TokenFeed(cfg.feed_config(), clock=self.clock)
            self.loop = SonicDecoderLoop(self.feed, self.decode_tick, lambda: self.robot.read().joint_pos,
                                         self.robot.write, self._default, kp=np.asarray(cfg.kp),
                                         kd=np.asarray(cfg.kd), ramp_s=cfg.ramp_s, fps=cfg.decoder_fps)
            if cfg.realtime:  # otherwise the caller drives `loop.tick()` (tests, a fake clock)
                self.loop.start()
        return self._state(p)

    def close(self, reason: str = "controller closed") -> None:
        """Threaded path: damping-only and the thread stopped (idempotent)."""
        if self.loop is not None:
            self.loop.stop(reason)

    def step(self, latent: np.ndarray, hand: np.ndarray) -> np.ndarray:
        if not self._hist:
            raise RuntimeError("call reset() before step()")
        latent = np.asarray(latent, dtype=np.float64)
        hand = np.clip(np.asarray(hand, dtype=np.float64), 0.0, 1.0)
        if latent.shape != (LATENT_DIM,) or hand.shape != (HAND_COMMAND_DIM,):
            raise ValueError(f"step expects latent ({LATENT_DIM},) and hand ({HAND_COMMAND_DIM},), "
                             f"got {latent.shape} and {hand.shape}")
        if not np.all(np.isfinite(latent)):
            raise ValueError("SonicOnnxController.step: latent is not finite (the executor must never send this)")
        if self.loop is not None:
            if self.loop.phase == "damp":
                raise SafetyStop(f"SONIC decoder loop is damping: {self.loop.reason}")
            self.feed.push(latent, hand)
            return self._state(self.robot.read())
        peak = float(np.max(np.abs(latent)))
        if peak > self.config.token_bound:
            logger.warning("SONIC token refused (|token| max %.3f > %.2f); holding the last one", peak,
                           self.config.token_bound)
            if self._last_latent is None:
                return self._state(self.robot.read())
            latent = self._last_latent
        self._last_latent = latent
        for token in self.resampler.push(latent):
            self._pace()
            self.robot.command(self.decode_tick(token, hand), hand)
        return self._state(self.robot.read())  # the state after this step's commands

    def decode_tick(self, token: np.ndarray, hand: np.ndarray | None = None) -> np.ndarray:
        """One 50 Hz decoder tick: read the robot, update the histories, run the decoder on
        `token`; returns the joint targets (MuJoCo order). `hand` is not the decoder's concern."""
        with self._lock:
            p = self.robot.read()
            self._push_history(self._frame(p))
            obs = self._observation(np.asarray(token, dtype=np.float64))
            raw = self.session.run([self.config.output_name], {self.config.input_name: obs})[0]
            action = np.asarray(raw, dtype=np.float64).reshape(SONIC_NUM_JOINTS)  # IsaacLab order
            self._hist["last_action"] = np.concatenate([self._hist["last_action"][1:], action[None]])
            self.ticks += 1
            return self.joint_targets(action)

    # ------------------------------------------------------------------ internals
    def joint_targets(self, action_isaaclab: np.ndarray) -> np.ndarray:
        """Raw decoder output (IsaacLab order) -> joint position targets (MuJoCo order)."""
        return self._default + action_isaaclab[ISAACLAB_TO_MUJOCO] * self._scale

    def _frame(self, p: SonicProprio) -> dict[str, np.ndarray]:
        q = np.asarray(p.joint_pos, dtype=np.float64)
        dq = np.asarray(p.joint_vel, dtype=np.float64)
        if q.shape != (SONIC_NUM_JOINTS,) or dq.shape != (SONIC_NUM_JOINTS,):
            raise ValueError(f"robot read: joint_pos/joint_vel must be ({SONIC_NUM_JOINTS},), got {q.shape}, "
                             f"{dq.shape}")
        return {
            "ang_vel": np.asarray(p.base_ang_vel, dtype=np.float64).reshape(3),
            "joint_pos": (q - self._default)[MUJOCO_TO_ISAACLAB],  # IsaacLab order
            "joint_vel": dq[MUJOCO_TO_ISAACLAB],
            "gravity": quat_rotate_inverse(p.base_quat, np.array([0.0, 0.0, -1.0])),
        }

    def _push_history(self, frame: dict[str, np.ndarray]) -> None:
        for k, v in frame.items():
            self._hist[k] = np.concatenate([self._hist[k][1:], v[None]])  # drop oldest, append newest

    def _observation(self, token: np.ndarray) -> np.ndarray:
        h = self._hist
        parts = [token, h["ang_vel"].ravel(), h["joint_pos"].ravel(), h["joint_vel"].ravel(),
                 h["last_action"].ravel(), h["gravity"].ravel()]  # SONIC_OBS_LAYOUT order, time-major
        obs = np.concatenate(parts).astype(np.float32)[None]  # (1, 994)
        assert obs.shape == (1, SONIC_OBS_DIM)
        return obs

    def _state(self, p: SonicProprio) -> np.ndarray:
        hand = np.asarray(p.hand_pos, dtype=np.float32).reshape(-1)
        if hand.shape != (self._emb.num_hand_joints,):
            raise ValueError(f"robot read: hand_pos must have {self._emb.num_hand_joints} values for "
                             f"embodiment {self.embodiment!r}, got {hand.shape}")
        state = np.concatenate([np.asarray(p.joint_pos, dtype=np.float32), hand, _torso_rot6d(p.base_quat)])
        assert state.shape == (self._emb.state_dim,)
        return state

    def _pace(self) -> None:
        if not self.config.realtime:
            return
        now = time.perf_counter()
        if self._next_tick_time > now:
            time.sleep(self._next_tick_time - now)
        elif now - self._next_tick_time > 1.0 / self.config.decoder_fps:
            logger.warning("SONIC tick %d is %.1f ms late", self.ticks, 1e3 * (now - self._next_tick_time))
            self._next_tick_time = now
        self._next_tick_time += 1.0 / self.config.decoder_fps
