"""The simulated household world: kinematic whole-body execution + object physics + grasping.

Per 30 Hz control step, :meth:`World.apply_target`:

1. moves the body joints toward ``target.joints`` within joint position limits and joint speed
   limits, and the fingers toward the pose of the hand command (:func:`omega0.sim.robot.hand_pose`);
2. integrates the base in the plane from ``base_velocity`` (heading frame) and ``yaw_rate``
   (speed-limited); the pelvis stays level (yaw only) and its height is set from forward
   kinematics so that the lowest foot contact sphere rests on the floor;
3. grasps: a hand whose command crosses 0.5 (closing) while its palm site is within
   ``grasp_distance`` of a graspable body (or does so within ``grasp_window_steps`` after closing)
   welds that body to the hand at the palm (an equality constraint; hand-object collision off
   while welded; doors and drawers are held by position only, so they swing/slide); opening the
   command (< 0.5) releases it, and so does a weld stretched past ``grasp_break_distance``;
4. runs the physics substeps for objects and articulations, with the robot moving at constant
   velocity between its old and new pose (infinite mass: it pushes doors, drawers and objects);
5. wipes stains under moving wipers.

SIMPLIFICATION (stated): this stands in for SONIC's physics-based tracking on the real robot. There
is no balance, no foot slip, no joint torque limit; ``target.base_height`` is not enforced (the
pelvis height follows from the leg joints with the feet on the floor); the robot passes through
static furniture and never collides with itself.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field

import mujoco
import numpy as np

from omega0.data.keys import VIEW_KEYS
from omega0.data.rotations import matrix_to_rot6d
from omega0.embodiment import get_embodiment
from omega0.sim import robot as R
from omega0.sim.grasping import SIDES, Grasping, _Grasp
from omega0.sim.scene import META_PREFIX, Region
from omega0.sim.types import NUM_BODY_JOINTS, WholeBodyTarget

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorldConfig:
    """Execution, grasp and wipe parameters."""

    control_hz: float = 30.0
    grasp_threshold: float = 0.5
    grasp_distance: float = 0.045  # m, palm site to the object's surface
    grasp_window_steps: int = 10  # a grasp can start only this many steps after the command closes
    grasp_break_distance: float = 0.10  # m: a weld stretched this far (e.g. a drawer pulled past its stop) lets go
    release_clearance: float = 0.01  # m: a released object collides with the robot again once this clear of it
    wipe_rate: float = 0.15  # stain level removed per step a wiper moves over it
    wipe_height: float = 0.05  # m above the stain surface a wiper counts as touching
    wipe_min_motion: float = 0.002  # m per step
    palms_wipe: bool = False  # bare hands wipe too
    settle_s: float = 0.3  # physics settle time on reset (objects come to rest)
    render_size: tuple[int, int] = (96, 96)

    def __post_init__(self) -> None:
        if self.control_hz <= 0:
            raise ValueError(f"WorldConfig.control_hz must be > 0, got {self.control_hz}")
        if not 0.0 < self.grasp_threshold < 1.0:
            raise ValueError(f"WorldConfig.grasp_threshold must be in (0, 1), got {self.grasp_threshold}")
        if self.grasp_distance <= 0 or self.release_clearance <= 0:
            raise ValueError("WorldConfig.grasp_distance and release_clearance must be > 0")


@dataclass
class _Snapshot:
    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    time: float
    eq_active: np.ndarray
    eq_data: np.ndarray
    conaffinity: np.ndarray
    stain_level: np.ndarray
    grasps: list = field(default_factory=list)
    pending: dict = field(default_factory=dict)
    base: tuple = ()
    command: np.ndarray | None = None
    steps: int = 0


class World(Grasping):
    """A compiled household scene with the G1; see the module docstring for the step semantics.

    ``World(spec)`` compiles ``spec`` (from :func:`omega0.sim.scene.new_scene` plus primitives);
    it adds the palm probes and the hand-object weld constraints first.
    """

    def __init__(self, spec: mujoco.MjSpec, config: WorldConfig = WorldConfig()):
        self.config = config
        self.embodiment = get_embodiment("g1_dex3")
        graspable = [n for kind, n, _ in _spec_meta(spec) if kind == "graspable"]
        if any(g.name == "left_palm_probe" for g in spec.geoms):
            raise ValueError(f"World: spec {spec.modelname!r} was already given to a World (it adds grasp welds); "
                             "build a fresh spec per World")
        for side, body in zip(SIDES, R.PALM_BODIES, strict=True):
            site = next(s for s in spec.sites if s.name == f"{side}_palm")
            spec.body(body).add_geom(name=f"{side}_palm_probe", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.005, 0, 0],
                                     pos=list(site.pos), contype=0, conaffinity=0, group=5, mass=0.0)
            for name in graspable:
                spec.add_equality(name=f"grasp_{side}_{name}", type=mujoco.mjtEq.mjEQ_WELD,
                                  objtype=mujoco.mjtObj.mjOBJ_BODY,
                                  name1=body, name2=name, active=False, solref=[0.02, 1.0])
        self.spec = spec
        try:
            self.model = spec.compile()
        except Exception as err:
            raise RuntimeError(f"could not compile the scene spec {spec.modelname!r}: {err}") from err
        m = self.model
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION  # the robot is driven kinematically
        self.data = mujoco.MjData(m)
        self.idx = R.RobotIndex.from_model(m)
        self.dt = 1.0 / config.control_hz
        n = self.dt / m.opt.timestep
        self.substeps = int(round(n))
        if abs(n - self.substeps) > 1e-6 or self.substeps < 1:
            raise ValueError(f"control period {self.dt} s is not a multiple of the physics timestep {m.opt.timestep} s")
        self._probe = np.array([m.geom(f"{s}_palm_probe").id for s in SIDES])
        self.graspable = {name: m.body(name).id for name in graspable}
        self._free_bodies = {b for b in self.graspable.values()
                             if m.body_jntnum[b] == 1 and m.jnt_type[m.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE}
        self._body_geoms = {b: np.flatnonzero(m.geom_bodyid == b) for b in self.graspable.values()}
        self._eq = {(s, name): m.equality(f"grasp_{SIDES[s]}_{name}").id for s in range(2) for name in graspable}
        self._conaff0 = m.geom_conaffinity.copy()
        meta = _spec_meta(spec)
        self.stains = {n: m.geom(n).id for kind, n, _ in meta if kind == "stain"}
        self._stain_radius = {n: json.loads(d).get("radius", 0.05) for kind, n, d in meta if kind == "stain"}
        self._stain_alpha0 = {n: float(m.geom_rgba[g, 3]) for n, g in self.stains.items()}
        self.wipers = [m.geom(n).id for kind, n, _ in meta if kind == "wiper"]
        self._robot_colliders = np.array([g for g in self.idx.robot_geoms if m.geom_contype[g] & R.ROBOT_BIT],
                                         dtype=int)
        self._renderer = None
        self._robot_qpos = self.idx.robot_qpos
        self._robot_dof = self.idx.robot_dof
        self._robot_qpos_ix = _as_slice(self._robot_qpos)  # the robot comes first: contiguous, a slice
        self._robot_dof_ix = _as_slice(self._robot_dof)
        self.reset()

    # ------------------------------------------------------------------ reset / state
    def reset(self, base: tuple[float, float, float] = (0.0, 0.0, 0.0), joints: np.ndarray | None = None,
              hand: tuple[float, float] = (0.0, 0.0)) -> None:
        """Reset physics to the spec's initial layout; robot at ``base`` = (x, y, yaw), standing."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.eq_active[:] = 0
        m.geom_conaffinity[:] = self._conaff0
        self._grasps = [_Grasp(), _Grasp()]
        self._pending: dict[int, int] = {}  # released body -> hand side, until clear of the palm
        self.stain_level = np.ones(len(self.stains))
        for name, g in self.stains.items():
            m.geom_rgba[g, 3] = self._stain_alpha0[name]
        self._command = np.asarray(hand, dtype=np.float64).copy()
        self._steps = 0
        j = R.STAND_JOINTS.copy() if joints is None else np.asarray(joints, dtype=np.float64).reshape(NUM_BODY_JOINTS)
        j = np.clip(j, self.idx.body_range[:, 0], self.idx.body_range[:, 1])
        self._x, self._y, self._yaw = float(base[0]), float(base[1]), float(base[2])
        self._vel = np.zeros(3)  # vx, vy (heading frame), yaw rate
        d.qpos[self.idx.body_qpos] = j
        d.qpos[self.idx.hand_qpos] = R.hand_pose(self._command)
        self._set_base(self._x, self._y, self._yaw)
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        settle = int(round(self.config.settle_s / m.opt.timestep))
        q_robot = d.qpos[self._robot_qpos].copy()
        for _ in range(settle):
            mujoco.mj_step(m, d)
            d.qpos[self._robot_qpos] = q_robot
            d.qvel[self._robot_dof] = 0.0
        d.time = 0.0
        mujoco.mj_forward(m, d)

    def _set_base(self, x: float, y: float, yaw: float) -> None:
        """Write the base pose with the pelvis level and the lowest foot on the floor (FK)."""
        d, i = self.data, self.idx.base_qpos
        d.qpos[i : i + 3] = (x, y, 0.0)
        d.qpos[i + 3 : i + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        mujoco.mj_kinematics(self.model, d)
        lowest = float(np.min(d.geom_xpos[self.idx.foot_geoms, 2]))
        d.qpos[i + 2] = R.FOOT_RADIUS - lowest

    def set_robot_state(self, state: np.ndarray) -> None:
        """Pose the robot from a 49-D ``g1_dex3`` state (joints, fingers, pelvis yaw from the 6-D
        rotation; the planar position is kept; the pelvis stays level with the feet on the floor)."""
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape != (self.embodiment.state_dim,):
            raise ValueError(f"set_robot_state: expected ({self.embodiment.state_dim},), got {state.shape}")
        sl = self.embodiment.state_slices()
        d, idx = self.data, self.idx
        d.qpos[idx.body_qpos] = np.clip(state[sl["body"]], idx.body_range[:, 0], idx.body_range[:, 1])
        d.qpos[idx.hand_qpos] = np.clip(state[sl["hand"]], idx.hand_range[:, 0], idx.hand_range[:, 1])
        col0 = state[sl["torso_rot6d"]][:3]
        self._yaw = float(np.arctan2(col0[1], col0[0]))
        self._vel = np.zeros(3)
        self._set_base(self._x, self._y, self._yaw)
        d.qvel[self._robot_dof] = 0.0
        mujoco.mj_forward(self.model, d)

    def snapshot(self) -> _Snapshot:
        m, d = self.model, self.data
        return _Snapshot(d.qpos.copy(), d.qvel.copy(), d.act.copy(), float(d.time), d.eq_active.copy(),
                         m.eq_data.copy(), m.geom_conaffinity.copy(), self.stain_level.copy(),
                         [_Grasp(g.body, g.eq, g.closed_steps) for g in self._grasps], dict(self._pending),
                         (self._x, self._y, self._yaw, self._vel.copy()), self._command.copy(), self._steps)

    def restore(self, snap: _Snapshot) -> None:
        m, d = self.model, self.data
        d.qpos[:], d.qvel[:], d.act[:] = snap.qpos, snap.qvel, snap.act
        d.time = snap.time
        d.eq_active[:] = snap.eq_active
        m.eq_data[:] = snap.eq_data
        m.geom_conaffinity[:] = snap.conaffinity
        self.stain_level = snap.stain_level.copy()
        for (name, g), lvl in zip(self.stains.items(), self.stain_level, strict=True):
            m.geom_rgba[g, 3] = lvl * self._stain_alpha0[name]
        self._grasps = [_Grasp(g.body, g.eq, g.closed_steps) for g in snap.grasps]
        self._pending = dict(snap.pending)
        self._x, self._y, self._yaw, vel = snap.base
        self._vel = vel.copy()
        self._command = snap.command.copy()
        self._steps = snap.steps
        mujoco.mj_forward(m, d)

    # ------------------------------------------------------------------ stepping
    def apply_target(self, target: WholeBodyTarget) -> None:
        """One 30 Hz control step toward ``target`` (see the module docstring)."""
        m, d, idx, dt = self.model, self.data, self.idx, self.dt
        q0 = d.qpos[self._robot_qpos].copy()
        self._move_robot(target)
        q1 = d.qpos[self._robot_qpos].copy()
        d.qpos[self._robot_qpos] = q0
        mujoco.mj_kinematics(m, d)  # grasp decisions on the pose at the start of the step
        self._update_grasps(np.asarray(target.hand, dtype=np.float64))
        # robot velocity over the step (finite difference of positions; the free joint via quaternions)
        qfull1 = d.qpos.copy()
        qfull1[self._robot_qpos] = q1
        vel = np.zeros(m.nv)
        mujoco.mj_differentiatePos(m, vel, dt, d.qpos, qfull1)
        v_robot = vel[self._robot_dof]
        wipe_before = self._wiper_points() if self.stains else None
        # the robot's poses at the end of each substep: joints linear, base yaw linear (quaternion rebuilt)
        b = idx.base_qpos - self._robot_qpos[0]  # the free joint's offset within the robot's qpos
        yaw0 = _yaw_of(q0[b + 3 : b + 7])
        dyaw = np.arctan2(np.sin(self._yaw - yaw0), np.cos(self._yaw - yaw0))
        a = np.arange(1, self.substeps + 1)[:, None] / self.substeps  # (S, 1)
        qs = q0[None, :] + a * (q1 - q0)[None, :]  # (S, nq_robot)
        yk = yaw0 + a[:, 0] * dyaw  # (S,)
        qs[:, b + 3] = np.cos(yk / 2)
        qs[:, b + 4 : b + 6] = 0.0
        qs[:, b + 6] = np.sin(yk / 2)
        rq, rv = self._robot_qpos_ix, self._robot_dof_ix
        for k in range(self.substeps):
            d.qvel[rv] = v_robot
            mujoco.mj_step(m, d)
            d.qpos[rq] = qs[k]
        d.qpos[self._robot_qpos] = q1
        d.qvel[self._robot_dof] = v_robot
        mujoco.mj_forward(m, d)
        self._break_overstretched()
        self._update_pending()
        self._wipe(wipe_before)
        self._steps += 1

    def _move_robot(self, target: WholeBodyTarget) -> None:
        """Steps 1-2: the robot's joints, fingers and base moved toward `target` within their limits (qpos)."""
        d, idx, dt = self.data, self.idx, self.dt
        # joints: position limits, then speed limits
        j_now = d.qpos[idx.body_qpos]
        j_tgt = np.clip(target.joints, idx.body_range[:, 0], idx.body_range[:, 1])
        step = np.clip(j_tgt - j_now, -R.BODY_VELOCITY_LIMITS * dt, R.BODY_VELOCITY_LIMITS * dt)
        j_new = j_now + step
        h_now = d.qpos[idx.hand_qpos]
        h_tgt = np.clip(R.hand_pose(target.hand), idx.hand_range[:, 0], idx.hand_range[:, 1])
        h_new = h_now + np.clip(h_tgt - h_now, -R.HAND_VELOCITY_LIMIT * dt, R.HAND_VELOCITY_LIMIT * dt)
        # base: planar velocity in the heading frame, speed-limited; yaw at the midpoint
        v = np.asarray(target.base_velocity, dtype=np.float64)
        speed = float(np.linalg.norm(v))
        if speed > R.MAX_BASE_SPEED:
            v = v * (R.MAX_BASE_SPEED / speed)
        wz = float(np.clip(target.yaw_rate, -R.MAX_YAW_RATE, R.MAX_YAW_RATE))
        ym = self._yaw + 0.5 * wz * dt
        c, s = np.cos(ym), np.sin(ym)
        self._x += (c * v[0] - s * v[1]) * dt
        self._y += (s * v[0] + c * v[1]) * dt
        self._yaw = float(np.arctan2(np.sin(self._yaw + wz * dt), np.cos(self._yaw + wz * dt)))
        self._vel = np.array([v[0], v[1], wz])
        d.qpos[idx.body_qpos] = j_new
        d.qpos[idx.hand_qpos] = h_new
        self._set_base(self._x, self._y, self._yaw)

    def hold(self, steps: int = 1, hand: np.ndarray | None = None) -> None:
        """Stand still for ``steps`` control steps (objects keep simulating)."""
        for _ in range(steps):
            self.apply_target(self.current_target(hand))

    def current_target(self, hand: np.ndarray | None = None) -> WholeBodyTarget:
        """A target that keeps the robot where it is (zero base velocity)."""
        return WholeBodyTarget(self.data.qpos[self.idx.body_qpos].copy(), np.zeros(2), 0.0, self.base_pose()[3],
                               self._command.copy() if hand is None else np.asarray(hand, dtype=np.float64))

    # ------------------------------------------------------------------ wiping
    def _wiper_points(self) -> np.ndarray:
        pts = [self.data.geom_xpos[g].copy() for g in self.wipers]
        if self.config.palms_wipe:
            pts += [self.data.site_xpos[s].copy() for s in self.idx.palm_sites]
        return np.array(pts).reshape(-1, 3)

    def _wipe(self, before: np.ndarray) -> None:
        if before is None or before.shape[0] == 0:
            return
        after = self._wiper_points()
        moved = np.linalg.norm((after - before)[:, :2], axis=1) > self.config.wipe_min_motion
        for k, (name, g) in enumerate(self.stains.items()):
            if self.stain_level[k] <= 0.0:
                continue
            c = self.data.geom_xpos[g]
            r = self._stain_radius[name]
            near = ((np.linalg.norm(after[:, :2] - c[:2], axis=1) < r + 0.03)
                    & (after[:, 2] - c[2] < self.config.wipe_height) & (after[:, 2] - c[2] > -0.02))
            if np.any(near & moved):
                self.stain_level[k] = max(0.0, self.stain_level[k] - self.config.wipe_rate)
                self.model.geom_rgba[g, 3] = self.stain_level[k] * self._stain_alpha0[name]

    def stain(self, name: str) -> float:
        """Dirt level of a stain (by its :class:`~omega0.sim.scene.Stain` name or geom name): 1 dirty .. 0 clean."""
        key = name if name in self.stains else f"{name}_stain"
        if key not in self.stains:
            raise KeyError(f"no stain {name!r}; stains: {sorted(self.stains)}")
        return float(self.stain_level[list(self.stains).index(key)])

    # ------------------------------------------------------------------ observations
    def robot_state(self) -> np.ndarray:
        """(49,) float32: 29 body joints, 14 hand joints, 6-D pelvis rotation (g1_dex3 layout)."""
        d, idx = self.data, self.idx
        rot = matrix_to_rot6d(d.xmat[idx.pelvis].reshape(3, 3))
        return np.concatenate([d.qpos[idx.body_qpos], d.qpos[idx.hand_qpos], rot]).astype(np.float32)

    def proprio(self) -> np.ndarray:
        """(33,) float32: 29 joints, pelvis height, base velocity in the heading frame (2), yaw rate."""
        d = self.data
        height = d.qpos[self.idx.base_qpos + 2]
        return np.concatenate([d.qpos[self.idx.body_qpos], [height], self._vel]).astype(np.float32)

    def base_pose(self) -> tuple[float, float, float, float]:
        """(x, y, yaw, z) of the pelvis."""
        return (self._x, self._y, self._yaw, float(self.data.qpos[self.idx.base_qpos + 2]))

    def base_velocity(self) -> np.ndarray:
        """(3,) commanded-and-executed vx, vy (heading frame), yaw rate of the last step."""
        return self._vel.copy()

    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self.idx.body_qpos].copy()

    def hand_positions(self) -> np.ndarray:
        return self.data.qpos[self.idx.hand_qpos].copy()

    def hand_command(self) -> np.ndarray:
        return self._command.copy()

    def palm_pos(self, side: str | int) -> np.ndarray:
        s = SIDES.index(side) if isinstance(side, str) else int(side)
        return self.data.site_xpos[self.idx.palm_sites[s]].copy()

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.body(name).xpos.copy()

    def body_quat(self, name: str) -> np.ndarray:
        return self.data.body(name).xquat.copy()

    def body_mat(self, name: str) -> np.ndarray:
        return self.data.body(name).xmat.reshape(3, 3).copy()

    def site_pos(self, name: str) -> np.ndarray:
        return self.data.site(name).xpos.copy()

    def geom_pos(self, name: str) -> np.ndarray:
        return self.data.geom(name).xpos.copy()

    def joint_pos(self, name: str) -> float:
        """Position of a 1-DoF joint (drawer slide, door hinge)."""
        j = self.model.joint(name)
        return float(self.data.qpos[j.qposadr[0]])

    def set_joint_pos(self, name: str, value: float) -> None:
        """Set a 1-DoF scene joint (e.g. start with a drawer open); not for robot joints."""
        j = self.model.joint(name)
        if j.bodyid[0] in self.idx.robot_bodies:  # a joint is the robot's when its body is
            raise ValueError(f"set_joint_pos: {name!r} is a robot joint; drive the robot with apply_target")
        self.data.qpos[j.qposadr[0]] = value
        self.data.qvel[j.dofadr[0]] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def set_body_pose(self, name: str, pos, quat=None) -> None:
        """Place a free body (item) at ``pos`` (and ``quat`` wxyz)."""
        b = self.model.body(name)
        jnt = int(self.model.body_jntadr[b.id])
        if jnt < 0 or self.model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"set_body_pose: body {name!r} has no free joint")
        a, v = self.model.jnt_qposadr[jnt], self.model.jnt_dofadr[jnt]
        self.data.qpos[a : a + 3] = pos
        if quat is not None:
            self.data.qpos[a + 3 : a + 7] = np.asarray(quat) / np.linalg.norm(quat)
        self.data.qvel[v : v + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def region_pose(self, region: Region) -> tuple[np.ndarray, np.ndarray]:
        """World center (3,) and rotation (3, 3) of a region."""
        if region.body is None:
            return np.asarray(region.center, dtype=np.float64), np.eye(3)
        d = self.data.body(region.body)
        rot = d.xmat.reshape(3, 3)
        return d.xpos + rot @ np.asarray(region.center), rot.copy()

    def in_region(self, region: Region, point) -> bool:
        c, rot = self.region_pose(region)
        local = rot.T @ (np.asarray(point, dtype=np.float64) - c)
        return bool(np.all(np.abs(local) <= np.asarray(region.half_size)))

    def touching(self, body_a: str, body_b: str) -> bool:
        """Whether any geom of body ``body_a`` is in contact with one of ``body_b``."""
        a, b = self.model.body(body_a).id, self.model.body(body_b).id
        gb = self.model.geom_bodyid
        for c in self.data.contact[: self.data.ncon]:
            pair = {int(gb[c.geom1]), int(gb[c.geom2])}
            if pair == {a, b}:
                return True
        return False

    def feet_height(self) -> np.ndarray:
        """(2,) lowest contact-sphere bottom of the left and right foot above the floor."""
        z = self.data.geom_xpos[self.idx.foot_geoms, 2] - R.FOOT_RADIUS
        return np.array([z[:4].min(), z[4:].min()])

    @property
    def time(self) -> float:
        return self._steps * self.dt

    @property
    def steps(self) -> int:
        return self._steps

    # ------------------------------------------------------------------ rendering
    def render(self, views=VIEW_KEYS) -> dict[str, np.ndarray]:
        """{view key: image} at ``config.render_size``; ego/exo RGB uint8 (H,W,3), exo depth uint16 mm (H,W)."""
        if self._renderer is None:
            from omega0.sim.render import SceneRenderer  # lazy: GL loads when a world first renders

            h, w = self.config.render_size
            self._renderer = SceneRenderer(self.model, height=h, width=w)
        return self._renderer.render(self.data, views)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _as_slice(ix: np.ndarray):
    """A slice when ``ix`` is a contiguous ascending range (faster numpy indexing), else ``ix``."""
    if ix.size and np.array_equal(ix, np.arange(ix[0], ix[0] + ix.size)):
        return slice(int(ix[0]), int(ix[0]) + ix.size)
    return ix


def _yaw_of(q: np.ndarray) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _spec_meta(spec: mujoco.MjSpec) -> list[tuple[str, str, str]]:
    """(kind, name, data) for every omega0 metadata text element in the spec."""
    out = []
    for t in spec.texts:
        parts = t.name.split(":", 2)
        if len(parts) == 3 and parts[0] == META_PREFIX:
            out.append((parts[1], parts[2], t.data))
    return out
