"""Retargeting canonical human keypoints to the G1: per-frame whole-body IK with mink.

    result = Retargeter().retarget(motion)      # motion: omega0.data.human_motion.HumanMotion
    result.joints (T, 29), result.base (T, 4) x, y, yaw, z; result.reference() (T, 33)

Per frame, mink solves a QP over the 29 body joints and the floating base:
  - keypoints: a position task per keypoint (omega0.data.human_motion.KEYPOINTS) from a G1 point
    (`ROBOT_KEYPOINTS`: a body origin or a site added on a body) to the human's;
  - pelvis level: the World keeps the pelvis level (yaw only), so the pelvis orientation is pulled
    to the human heading (roll/pitch hard, yaw soft) and, after every step, roll and pitch are
    projected out of the base quaternion;
  - foot contact stickiness: a human foot counts as planted while its toe keypoint is low and
    slow (`contact_height`, `contact_speed`, runs shorter than `contact_min_frames` dropped);
    while planted, the robot's foot site is held flat on the floor where the contact began, and
    that foot's ankle/toe keypoint tasks are off, so the foot does not slide;
  - posture: a weak pull to the nominal standing pose (hands fixed open);
  - limits: joint position limits and the World's joint speed limits (`VelocityLimit`, split
    over the iterations of a frame).
Each frame is warm-started from the previous one. After the pass, joints and base are smoothed
in time (a Gaussian of `smoothing_sigma` frames, zero phase, within runs of one contact state so
that smoothing does not move a planted foot) and clipped to the limits again;
the keypoint error is measured on the smoothed result, in the World's pose (pelvis level).

Simplifications (stated): one uniform scale (robot height / subject height), so the G1's
proportions differ from the human's by a few centimetres per keypoint; the human's pelvis tilt
and anything the World cannot pose (a foot on a box while the other is on the floor makes the
World lower the robot, see `omega0.sim.world`) are left to the replay filter.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import mujoco
import numpy as np

from omega0.data.human_motion import KEYPOINTS, KP, HumanMotion, heading_yaw
from omega0.embodiment import G1_BODY_JOINTS
from omega0.sim.motion.robot_model import foot_site_height, kinematic_spec
from omega0.sim.robot import BODY_VELOCITY_LIMITS, FOOT_SITES, STAND_JOINTS

# G1 point of each keypoint: (body, offset in the body frame). Offsets put sites where the human
# joint centres fall on the robot: the pelvis keypoint between the hip-pitch joints, the toe
# between the front foot spheres, spine and head on the torso.
ROBOT_KEYPOINTS: dict[str, tuple[str, tuple[float, float, float]]] = {
    "pelvis": ("pelvis", (0.0, 0.0, -0.103)),
    "spine": ("torso_link", (0.0, 0.0, 0.11)),
    "head": ("torso_link", (0.03, 0.0, 0.38)),
    **{f"{s}_{k}": (f"{s}_{b}", (0.0, 0.0, 0.0)) for s in ("left", "right") for k, b in (
        ("hip", "hip_pitch_link"), ("knee", "knee_link"), ("ankle", "ankle_roll_link"),
        ("shoulder", "shoulder_roll_link"), ("elbow", "elbow_link"), ("wrist", "wrist_yaw_link"))},
    "left_toe": ("left_ankle_roll_link", (0.12, 0.0, -0.03)),
    "right_toe": ("right_ankle_roll_link", (0.12, 0.0, -0.03)),
}
SIDES = ("left", "right")


@dataclass(frozen=True)
class RetargetConfig:
    """Costs, contact detection, smoothing and the iteration budget of the retargeting IK."""

    iterations: int = 3  # QP steps per frame (warm-started)
    first_frame_iterations: int = 60
    keypoint_cost: float = 1.0
    keypoint_costs: dict[str, float] = field(default_factory=lambda: {"spine": 0.3, "head": 0.5, "pelvis": 2.0})
    pelvis_orientation_cost: tuple[float, float, float] = (10.0, 10.0, 0.5)  # roll, pitch, yaw
    foot_contact_cost: float = 10.0
    foot_contact_orientation_cost: float = 2.0
    posture_cost: float = 0.02
    damping: float = 1e-3
    contact_height: float = 0.05  # m (robot scale): toe keypoint at most this high ...
    contact_speed: float = 0.30  # m/s ... and at most this fast to count as planted
    contact_min_frames: int = 3  # shorter plants are dropped, shorter lifts filled
    smoothing_sigma: float = 1.0  # frames; 0 = no smoothing
    velocity_limits: bool = True

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.first_frame_iterations < 1:
            raise ValueError(f"RetargetConfig: iterations must be >= 1: {self}")
        if self.smoothing_sigma < 0 or self.contact_min_frames < 1:
            raise ValueError(f"RetargetConfig: smoothing_sigma >= 0 and contact_min_frames >= 1 required: {self}")
        unknown = set(self.keypoint_costs) - set(KEYPOINTS)
        if unknown:
            raise ValueError(f"RetargetConfig.keypoint_costs: unknown keypoints {sorted(unknown)}")


@dataclass
class Retargeted:
    """The G1 motion retargeted from one human motion (arrays per frame)."""

    name: str
    source: str
    fps: float
    joints: np.ndarray  # (T, 29) body joints, embodiment order
    base: np.ndarray  # (T, 4) pelvis x, y, yaw (unwrapped), z
    contacts: np.ndarray  # (T, 2) bool: left/right human foot planted
    human: np.ndarray  # (T, 15, 3) the target keypoints
    robot: np.ndarray  # (T, 15, 3) the G1's keypoints
    foot_slip: np.ndarray  # (T, 2) m: planted-foot motion since the previous frame (0 when not planted)

    @property
    def frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def keypoint_error(self) -> np.ndarray:
        """(T, 15) distance (m) of each G1 keypoint from its human target."""
        return np.linalg.norm(self.robot - self.human, axis=-1)

    def keypoint_error_cm(self) -> dict[str, float]:
        e = self.keypoint_error * 100.0
        return {"mean": float(e.mean()), "p95": float(np.percentile(e, 95)),
                **{k: float(e[:, i].mean()) for i, k in enumerate(KEYPOINTS)}}

    def reference(self) -> np.ndarray:
        """(T, 33) reference frames [joints 29, vx, vy (heading frame), yaw rate, height] (float32)."""
        dt = 1.0 / self.fps
        xy, yaw = self.base[:, :2], self.base[:, 2]
        v = np.gradient(xy, dt, axis=0) if self.frames > 1 else np.zeros_like(xy)
        wz = np.gradient(yaw, dt) if self.frames > 1 else np.zeros_like(yaw)
        c, s = np.cos(yaw), np.sin(yaw)
        v_head = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)
        return np.concatenate([self.joints, v_head, wz[:, None], self.base[:, 3:4]], axis=1).astype(np.float32)


@functools.lru_cache(maxsize=1)
def _model_xml() -> str:
    spec = kinematic_spec()
    for name, (body, offset) in ROBOT_KEYPOINTS.items():
        spec.body(body).add_site(name=f"kp_{name}", pos=list(offset), size=[0.01, 0, 0])
    return spec.to_xml()


def retarget_model() -> mujoco.MjModel:
    """The kinematic G1 (free base, 29 body + 14 hand joints) with a `kp_<keypoint>` site per keypoint."""
    return mujoco.MjModel.from_xml_string(_model_xml())


def detect_contacts(keypoints: np.ndarray, fps: float, cfg: RetargetConfig) -> np.ndarray:
    """(T, 2) bool: each human foot planted (toe low and slow), short runs dropped."""
    out = np.zeros((keypoints.shape[0], 2), dtype=bool)
    for k, side in enumerate(SIDES):
        toe = keypoints[:, KP[f"{side}_toe"]]
        speed = (np.linalg.norm(np.gradient(toe[:, :2], 1.0 / fps, axis=0), axis=1) if len(toe) > 1
                 else np.zeros(len(toe)))
        low = np.minimum(toe[:, 2], keypoints[:, KP[f"{side}_ankle"], 2]) < cfg.contact_height
        planted = low & (speed < cfg.contact_speed)
        # fill short lifts (jitter), then drop short plants
        filled = ~_drop_short_runs(~planted, cfg.contact_min_frames, keep_edges=True)
        out[:, k] = _drop_short_runs(filled, cfg.contact_min_frames)
    return out


def _drop_short_runs(mask: np.ndarray, min_len: int, keep_edges: bool = False) -> np.ndarray:
    """`mask` with runs of True shorter than min_len set False (with keep_edges, not those at either end)."""
    out = mask.copy()
    t = 0
    while t < len(mask):
        if mask[t]:
            end = t
            while end < len(mask) and mask[end]:
                end += 1
            if end - t < min_len and not (keep_edges and (t == 0 or end == len(mask))):
                out[t:end] = False
            t = end
        else:
            t += 1
    return out


def _runs(contacts: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) runs of frames with the same contact state."""
    change = np.flatnonzero(np.any(contacts[1:] != contacts[:-1], axis=1)) + 1
    edges = [0, *change.tolist(), len(contacts)]
    return list(zip(edges[:-1], edges[1:], strict=True))


def gaussian_smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Zero-phase Gaussian smoothing along axis 0 (edges padded by reflection)."""
    if sigma <= 0 or len(x) < 3:
        return x.copy()
    r = max(1, int(np.ceil(3 * sigma)))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.pad(x, [(r, r)] + [(0, 0)] * (x.ndim - 1), mode="reflect" if len(x) > r else "edge")
    flat = pad.reshape(pad.shape[0], -1)
    out = np.stack([np.convolve(flat[:, i], k, mode="valid") for i in range(flat.shape[1])], axis=1)
    return out.reshape(x.shape)


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _quat_yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


class Retargeter:
    """Whole-body IK from canonical human keypoints to the G1 (see the module docstring)."""

    def __init__(self, config: RetargetConfig | None = None) -> None:
        import mink  # lazy: the sim extra (mink)

        self.config = cfg = config or RetargetConfig()
        self.mink = mink
        self.model = m = retarget_model()
        self.configuration = mink.Configuration(m)
        self.body_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in G1_BODY_JOINTS])
        self.body_range = np.array([m.jnt_range[m.joint(n).id] for n in G1_BODY_JOINTS])
        self.kp_sites = np.array([m.site(f"kp_{k}").id for k in KEYPOINTS])
        self.kp_tasks = [mink.FrameTask(f"kp_{k}", "site", position_cost=cfg.keypoint_costs.get(k, cfg.keypoint_cost),
                                        orientation_cost=0.0) for k in KEYPOINTS]
        self.pelvis_task = mink.FrameTask("pelvis", "body", position_cost=0.0,
                                          orientation_cost=np.asarray(cfg.pelvis_orientation_cost))
        self.foot_tasks = [mink.FrameTask(FOOT_SITES[k], "site", position_cost=cfg.foot_contact_cost,
                                          orientation_cost=cfg.foot_contact_orientation_cost) for k in range(2)]
        posture_cost = np.full(m.nv, cfg.posture_cost)
        posture_cost[:6] = 0.0  # the base is free
        hand_dofs = [m.jnt_dofadr[j] for j in range(m.njnt)
                     if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE and m.joint(j).name not in G1_BODY_JOINTS]
        posture_cost[hand_dofs] = 10.0  # fingers stay open (no human hand keypoints)
        self.posture_task = mink.PostureTask(m, cost=posture_cost)
        q0 = m.qpos0.copy()
        q0[self.body_qadr] = STAND_JOINTS
        self.posture_task.set_target(q0)
        self.limits = [mink.ConfigurationLimit(m)]
        if cfg.velocity_limits:
            self.limits.append(mink.VelocityLimit(m, dict(zip(G1_BODY_JOINTS, BODY_VELOCITY_LIMITS, strict=True))))
        self._limits_first = [mink.ConfigurationLimit(m)]
        self._foot_site_z = None

    # ---------------------------------------------------------------------------------
    def _fk(self, q: np.ndarray) -> mujoco.MjData:
        d = self.configuration.data
        d.qpos[:] = q
        mujoco.mj_kinematics(self.model, d)
        return d

    def _level(self) -> None:
        """Project roll and pitch out of the base orientation (the World keeps the pelvis level)."""
        q = self.configuration.q.copy()
        q[3:7] = _yaw_quat(_quat_yaw(q[3:7]))
        self.configuration.update(q)

    def _step(self, tasks, dt: float, limits) -> None:
        vel = self.mink.solve_ik(self.configuration, tasks, dt, "daqp", damping=self.config.damping, limits=limits)
        self.configuration.integrate_inplace(vel, dt)
        self._level()

    def _initial_q(self, kp0: np.ndarray, yaw0: float) -> np.ndarray:
        m = self.model
        q = m.qpos0.copy()
        q[self.body_qadr] = STAND_JOINTS
        q[3:7] = _yaw_quat(yaw0)
        q[0:3] = (0.0, 0.0, 0.0)
        d = self._fk(q)
        off = d.site_xpos[self.kp_sites[KP["pelvis"]]] - d.xpos[m.body("pelvis").id]
        q[0:3] = kp0[KP["pelvis"]] - off
        return q

    def retarget(self, motion: HumanMotion) -> Retargeted:
        """Retarget every frame of `motion` (canonical keypoints) to G1 joints and base poses."""
        mink, cfg, m = self.mink, self.config, self.model
        kp = np.asarray(motion.keypoints, dtype=np.float64)
        T = kp.shape[0]
        yaw_h = np.unwrap(heading_yaw(kp))
        contacts = detect_contacts(kp, motion.fps, cfg)
        self.configuration.update(self._initial_q(kp[0], float(yaw_h[0])))
        foot_site_ids = [m.site(FOOT_SITES[k]).id for k in range(2)]
        foot_z = self._foot_site_height()
        anchors: list[mink.SE3 | None] = [None, None]
        qs = np.empty((T, m.nq))
        dt = 1.0 / motion.fps
        for t in range(T):
            for i, task in enumerate(self.kp_tasks):
                task.set_target(mink.SE3.from_translation(kp[t, i]))
            self.pelvis_task.set_target(mink.SE3.from_rotation(mink.SO3.from_rpy_radians(0.0, 0.0, float(yaw_h[t]))))
            tasks = [self.pelvis_task, self.posture_task]
            for k in range(len(SIDES)):
                if contacts[t, k] and t > 0:
                    if anchors[k] is None:  # contact begins: hold the foot flat where it is now
                        d = self.configuration.data
                        p = d.site_xpos[foot_site_ids[k]].copy()
                        p[2] = foot_z
                        yaw = float(np.arctan2(d.site_xmat[foot_site_ids[k]].reshape(3, 3)[1, 0],
                                               d.site_xmat[foot_site_ids[k]].reshape(3, 3)[0, 0]))
                        anchors[k] = mink.SE3.from_rotation_and_translation(
                            mink.SO3.from_rpy_radians(0.0, 0.0, yaw), p)
                    self.foot_tasks[k].set_target(anchors[k])
                    tasks.append(self.foot_tasks[k])
                else:
                    anchors[k] = None
            skip = {KP[f"{s}_{j}"] for k, s in enumerate(SIDES) if anchors[k] is not None for j in ("ankle", "toe")}
            tasks += [task for i, task in enumerate(self.kp_tasks) if i not in skip]
            if t == 0:
                for _ in range(cfg.first_frame_iterations):
                    self._step(tasks, 0.05, self._limits_first)
            else:
                n = cfg.iterations
                for _ in range(n):
                    self._step(tasks, dt / n, self.limits)
            qs[t] = self.configuration.q
        return self._finish(motion, qs, kp, contacts)

    def _foot_site_height(self) -> float:
        return foot_site_height()

    def _finish(self, motion: HumanMotion, qs: np.ndarray, kp: np.ndarray, contacts: np.ndarray) -> Retargeted:
        cfg = self.config
        joints = qs[:, self.body_qadr]
        yaw = np.unwrap([_quat_yaw(q[3:7]) for q in qs])
        base = np.concatenate([qs[:, 0:2], yaw[:, None], qs[:, 2:3]], axis=1)
        if cfg.smoothing_sigma > 0:  # within runs of one contact state: a planted foot stays planted
            for a, b in _runs(contacts):
                joints[a:b] = gaussian_smooth(joints[a:b], cfg.smoothing_sigma)
                base[a:b] = gaussian_smooth(base[a:b], cfg.smoothing_sigma)
        joints = np.clip(joints, self.body_range[:, 0], self.body_range[:, 1])
        robot, feet = self.keypoints(joints, base, with_feet=True)
        slip = np.zeros((len(joints), 2))
        moved = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)  # (T-1, 2)
        both = contacts[1:] & contacts[:-1]
        slip[1:] = np.where(both, moved, 0.0)
        return Retargeted(motion.name, motion.source, motion.fps, joints, base, contacts, kp, robot, slip)

    def keypoints(self, joints: np.ndarray, base: np.ndarray, with_feet: bool = False):
        """G1 keypoints (T, 15, 3) for joints (T, 29) and base (T, 4) x, y, yaw, z, pelvis level;
        with_feet: also the foot-site positions (T, 2, 3)."""
        m = self.model
        q = m.qpos0.copy()
        T = len(joints)
        out = np.empty((T, len(KEYPOINTS), 3))
        feet = np.empty((T, 2, 3))
        foot_sites = [m.site(FOOT_SITES[k]).id for k in range(2)]
        for t in range(T):
            q[self.body_qadr] = joints[t]
            q[0:3] = (base[t, 0], base[t, 1], base[t, 3])
            q[3:7] = _yaw_quat(float(base[t, 2]))
            d = self._fk(q)
            out[t] = d.site_xpos[self.kp_sites]
            feet[t] = d.site_xpos[foot_sites]
        return (out, feet) if with_feet else out


def retarget(motion: HumanMotion, config: RetargetConfig | None = None) -> Retargeted:
    """Retarget one canonical motion with a fresh :class:`Retargeter`."""
    return Retargeter(config).retarget(motion)
