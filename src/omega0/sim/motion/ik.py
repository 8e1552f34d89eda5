"""Whole-body inverse kinematics for the G1: damped least squares on MuJoCo Jacobians.

The IK works in the robot's *heading frame*: the pelvis sits at (0, 0, height) with an
upright orientation facing +x. The World moves the base kinematically from
base_velocity / yaw_rate / base_height, so the expert only needs the 29 body joints for a
given pelvis height; the base itself is never an IK variable.

Tasks (weighted, stacked into one damped least-squares step, iterated):
  - both feet: position + orientation (flat on the floor, given yaw) — high weight;
  - left/right palm positions (optional, per hand) and a soft palm orientation;
  - torso orientation (pitch for bending, yaw for twisting), soft;
  - posture regularization toward a nominal pose (null-space preference).
Joint limits are enforced by clipping after each step.

Simplification (stated): no balance — the kinematic World carries the base, so the IK
keeps neither the centre of mass nor the ZMP over the support polygon.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import mujoco
import numpy as np

from omega0.embodiment import G1_BODY_JOINTS
from omega0.registry import lookup
from omega0.sim.motion.robot_model import FOOT_SITES, PALM_SITES, load_robot_model

# Nominal standing posture (29 body joints, embodiment order): knees slightly bent, arms
# as in the World's stand pose (relaxed beside the body, elbows bent forward).
_NOMINAL = {
    "left_hip_pitch_joint": -0.20,
    "right_hip_pitch_joint": -0.20,
    "left_knee_joint": 0.42,
    "right_knee_joint": 0.42,
    "left_ankle_pitch_joint": -0.22,
    "right_ankle_pitch_joint": -0.22,
    "left_shoulder_pitch_joint": 0.20,
    "right_shoulder_pitch_joint": 0.20,
    "left_shoulder_roll_joint": 0.20,
    "right_shoulder_roll_joint": -0.20,
    "left_elbow_joint": 1.28,
    "right_elbow_joint": 1.28,
}
NOMINAL_POSTURE = np.array([_NOMINAL.get(n, 0.0) for n in G1_BODY_JOINTS], dtype=np.float64)
LEG_INDEX = np.array([i for i, n in enumerate(G1_BODY_JOINTS) if any(k in n for k in ("hip", "knee", "ankle"))])


@dataclass(frozen=True)
class IKConfig:
    """Weights and iteration budget of the damped least-squares IK."""

    iterations: int = 12
    damping: float = 1e-3
    foot_weight: float = 10.0
    palm_weight: float = 2.0
    palm_ori_weight: float = 0.3
    torso_weight: float = 0.6
    posture_weight: float = 0.06
    free_arm_posture_weight: float = 1.0
    max_step: float = 0.35  # rad per iteration, per joint
    tolerance: float = 1e-4  # m; stop when every position error is below this
    step_tolerance: float = 3e-4  # rad; stop when no joint moves more than this in an iteration
    retry_foot_error: float = 0.03  # m; a worse foot miss re-solves the legs from the nominal posture

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError(f"IKConfig.iterations must be >= 1, got {self.iterations}")
        for name in ("damping", "foot_weight", "palm_weight", "palm_ori_weight", "torso_weight", "posture_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"IKConfig.{name} must be >= 0, got {getattr(self, name)}")


IK_PRESETS: dict[str, IKConfig] = {
    "sim": IKConfig(),
    "tiny": IKConfig(iterations=6),
    "precise": IKConfig(iterations=40, tolerance=2e-5),
}


def get_ik_config(name: str) -> IKConfig:
    return lookup(IK_PRESETS, name, "IK preset")


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(pitch: float) -> np.ndarray:
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def orientation_error(r_target: np.ndarray, r_current: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame) taking r_current to r_target."""
    r_err = r_target @ r_current.T
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, r_err.reshape(-1))
    vel = np.empty(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


@dataclass
class IKTargets:
    """Targets in the heading frame (pelvis at (0, 0, pelvis_height), facing +x).

    feet: (x, y, z, yaw) of each foot site; palms: (3,) positions or None (arm relaxes to
    the nominal pose); palm_rot: optional (3, 3) target orientations of the palm sites;
    palm_normal: optional (3,) direction the palm should face (2-DoF, fingers free), e.g.
    (0, 0, -1) for a top-down grasp;
    torso_pitch / torso_yaw: torso_link orientation relative to the heading frame.
    """

    pelvis_height: float
    left_foot: np.ndarray
    right_foot: np.ndarray
    left_palm: np.ndarray | None = None
    right_palm: np.ndarray | None = None
    left_palm_rot: np.ndarray | None = None
    right_palm_rot: np.ndarray | None = None
    left_palm_normal: np.ndarray | None = None
    right_palm_normal: np.ndarray | None = None
    torso_pitch: float = 0.0
    torso_yaw: float = 0.0
    posture: np.ndarray = field(default_factory=lambda: NOMINAL_POSTURE.copy())


@dataclass
class IKResult:
    joints: np.ndarray  # (29,) embodiment order
    foot_error: float  # m, worst foot position error
    palm_error: dict[str, float]  # m, per constrained palm


class WholeBodyIK:
    """Damped least-squares whole-body IK on a robot-only MuJoCo model."""

    def __init__(self, config: IKConfig | None = None, model: mujoco.MjModel | None = None):
        self.config = config or IKConfig()
        self.model = model if model is not None else load_robot_model()
        self.data = mujoco.MjData(self.model)
        m = self.model
        jids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in G1_BODY_JOINTS]
        if min(jids) < 0:
            missing = [n for n, j in zip(G1_BODY_JOINTS, jids, strict=True) if j < 0]
            raise ValueError(f"robot model lacks body joints {missing}")
        self.qadr = np.array([m.jnt_qposadr[j] for j in jids])
        self.dadr = np.array([m.jnt_dofadr[j] for j in jids])
        self.lower = np.array([m.jnt_range[j][0] for j in jids])
        self.upper = np.array([m.jnt_range[j][1] for j in jids])
        self.site = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s)
                     for n, s in {**PALM_SITES, **FOOT_SITES}.items()}
        if min(self.site.values()) < 0:
            raise ValueError(f"robot model lacks sites {PALM_SITES | FOOT_SITES}")
        self.torso_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso_link")
        arm = {side: [i for i, n in enumerate(G1_BODY_JOINTS) if n.startswith(f"{side}_") and
                      any(k in n for k in ("shoulder", "elbow", "wrist"))] for side in ("left", "right")}
        self.arm_index = {k: np.array(v) for k, v in arm.items()}
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self.foot_rot0 = {}
        self._set_base(NOMINAL_POSTURE, 0.79)
        for side in ("left", "right"):
            sid = self.site[f"{side}_foot"]
            self.foot_rot0[side] = self.data.site_xmat[sid].reshape(3, 3).copy()  # flat foot at zero joints ~ identity

    # ----------------------------------------------------------------------------------
    def _set_base(self, q: np.ndarray, height: float) -> None:
        d = self.data
        d.qpos[:] = self.model.qpos0
        d.qpos[0:3] = (0.0, 0.0, height)
        d.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        d.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_comPos(self.model, d)

    def forward(self, q: np.ndarray, height: float) -> dict[str, np.ndarray]:
        """Site positions (heading frame) for joints q at pelvis height."""
        self._set_base(np.asarray(q, dtype=np.float64), height)
        return {n: self.data.site_xpos[s].copy() for n, s in self.site.items()}

    def site_pose(self, q: np.ndarray, height: float, name: str) -> tuple[np.ndarray, np.ndarray]:
        self._set_base(np.asarray(q, dtype=np.float64), height)
        s = self.site[name]
        return self.data.site_xpos[s].copy(), self.data.site_xmat[s].reshape(3, 3).copy()

    def _site_rows(self, name: str, pos_t, rot_t, wp: float, wr: float, rows: list, errs: list) -> float:
        m, d = self.model, self.data
        s = self.site[name]
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, s)
        e = np.asarray(pos_t) - d.site_xpos[s]
        rows.append(wp * self._jacp[:, self.dadr])
        errs.append(wp * e)
        if rot_t is not None and wr > 0:
            er = orientation_error(rot_t, d.site_xmat[s].reshape(3, 3))
            rows.append(wr * self._jacr[:, self.dadr])
            errs.append(wr * er)
        return float(np.linalg.norm(e))

    def _normal_rows(self, side: str, normal, w: float, rows: list, errs: list) -> None:
        """Align the palm normal (wrist -y for the left hand, +y for the right) with a direction."""
        d = self.data
        s = self.site[f"{side}_palm"]
        mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, s)
        axis = d.site_xmat[s].reshape(3, 3)[:, 1] * (-1.0 if side == "left" else 1.0)
        goal = np.asarray(normal, dtype=np.float64)
        goal = goal / np.linalg.norm(goal)
        proj = np.eye(3) - np.outer(axis, axis)
        rows.append(w * proj @ self._jacr[:, self.dadr])
        errs.append(w * np.cross(axis, goal))

    def palm_normal(self, q: np.ndarray, height: float, side: str) -> np.ndarray:
        _, rot = self.site_pose(q, height, f"{side}_palm")
        return rot[:, 1] * (-1.0 if side == "left" else 1.0)

    def solve(self, targets: IKTargets, q_init: np.ndarray | None = None) -> IKResult:
        """Joints (29,) that best reach the targets, warm-started from q_init.

        A warm start can leave a leg stretched straight (a singularity the damped step cannot
        leave) when a foot target is briefly out of reach; if a foot then misses by more than
        ``retry_foot_error``, the legs are solved again from the nominal posture and the better
        solution is kept.
        """
        res = self._solve(targets, q_init)
        if q_init is not None and res.foot_error > self.config.retry_foot_error:
            q_retry = np.array(q_init, dtype=np.float64)
            q_retry[LEG_INDEX] = NOMINAL_POSTURE[LEG_INDEX]
            alt = self._solve(targets, q_retry)
            if alt.foot_error < res.foot_error:
                return alt
        return res

    def _solve(self, targets: IKTargets, q_init: np.ndarray | None) -> IKResult:
        cfg = self.config
        q = np.clip(np.array(NOMINAL_POSTURE if q_init is None else q_init, dtype=np.float64), self.lower, self.upper)
        posture = np.asarray(targets.posture, dtype=np.float64)
        w_post = np.full(29, cfg.posture_weight)
        for side in ("left", "right"):
            if getattr(targets, f"{side}_palm") is None:
                w_post[self.arm_index[side]] = cfg.free_arm_posture_weight
        torso_rot = rot_z(targets.torso_yaw) @ rot_y(targets.torso_pitch)
        foot_err = palm_errs = None
        for _ in range(cfg.iterations):
            self._set_base(q, targets.pelvis_height)
            rows: list[np.ndarray] = []
            errs: list[np.ndarray] = []
            foot_err = 0.0
            for side in ("left", "right"):
                f = np.asarray(getattr(targets, f"{side}_foot"), dtype=np.float64)
                foot_err = max(foot_err, self._site_rows(
                    f"{side}_foot", f[:3], rot_z(f[3]) @ self.foot_rot0[side], cfg.foot_weight, cfg.foot_weight, rows,
                    errs))
            palm_errs = {}
            for side in ("left", "right"):
                p = getattr(targets, f"{side}_palm")
                if p is not None:
                    palm_errs[side] = self._site_rows(
                        f"{side}_palm", p, getattr(targets, f"{side}_palm_rot"), cfg.palm_weight, cfg.palm_ori_weight,
                        rows, errs)
                    n = getattr(targets, f"{side}_palm_normal")
                    if n is not None:
                        self._normal_rows(side, n, cfg.palm_ori_weight, rows, errs)
            mujoco.mj_jacBody(self.model, self.data, self._jacp, self._jacr, self.torso_body)
            er = orientation_error(torso_rot, self.data.xmat[self.torso_body].reshape(3, 3))
            rows.append(cfg.torso_weight * self._jacr[:, self.dadr])
            errs.append(cfg.torso_weight * er)
            if foot_err < cfg.tolerance and all(v < cfg.tolerance for v in palm_errs.values()):
                break
            jac = np.concatenate(rows, axis=0)  # (rows, 29)
            err = np.concatenate(errs, axis=0)
            h = jac.T @ jac + np.diag(w_post**2 + cfg.damping)
            g = jac.T @ err + w_post**2 * (posture - q)
            dq = np.linalg.solve(h, g)
            dq = np.clip(dq, -cfg.max_step, cfg.max_step)
            q_new = np.clip(q + dq, self.lower, self.upper)
            step = float(np.max(np.abs(q_new - q)))
            q = q_new
            if step < cfg.step_tolerance:  # converged (warm starts usually stop in a few iterations)
                break
        # Final errors at the returned joints.
        pos = self.forward(q, targets.pelvis_height)
        foot_err = max(float(np.linalg.norm(pos[f"{s}_foot"] - np.asarray(getattr(targets, f"{s}_foot"))[:3]))
                       for s in ("left", "right"))
        palm_errs = {s: float(np.linalg.norm(pos[f"{s}_palm"] - getattr(targets, f"{s}_palm")))
                     for s in ("left", "right") if getattr(targets, f"{s}_palm") is not None}
        return IKResult(joints=q.astype(np.float64), foot_error=foot_err, palm_error=palm_errs)


@functools.lru_cache(maxsize=1)
def nominal_feet(height: float = 0.76) -> dict[str, np.ndarray]:
    """Foot site positions (heading frame) of the nominal posture at a pelvis height."""
    ik = WholeBodyIK()
    return {k: v for k, v in ik.forward(NOMINAL_POSTURE, height).items() if k.endswith("foot")}
