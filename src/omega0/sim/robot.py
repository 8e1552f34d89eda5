"""The simulated Unitree G1 with Dex3 hands: MjSpec construction and index maps.

The robot is driven KINEMATICALLY by :class:`omega0.sim.world.World` (a stated simplification that
stands in for SONIC's physics-based tracking): every robot DoF gets a very large armature and gravity
compensation, so during the physics substeps it moves at the commanded velocity and pushes objects
as if it had infinite mass, and its pose is written exactly at the end of each control step.

Collision bits (see also :mod:`omega0.sim.scene`):
  robot geoms     contype=ROBOT_BIT (2), conaffinity=0  -> never collide with each other or the floor
  movable things  conaffinity includes ROBOT_BIT        -> the robot pushes them
  static things   conaffinity=1                         -> the robot passes through (no balance to lose)
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

from omega0.embodiment import DEX3_HAND_JOINTS, G1_BODY_JOINTS
from omega0.sim import assets

ROBOT_BIT = 2
STATIC_BIT = 1
BASE_JOINT = "floating_base_joint"
PELVIS = "pelvis"
TORSO = "torso_link"
HEAD_BODY = TORSO  # the head mesh is a geom on torso_link
EGO_CAMERA = "ego"
PALM_SITES = ("left_palm", "right_palm")
PALM_BODIES = ("left_wrist_yaw_link", "right_wrist_yaw_link")
FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")
FOOT_SITES = ("left_foot", "right_foot")
FOOT_GEOMS = tuple(f"{side}_foot_{i}" for side in ("left", "right") for i in range(4))
FOOT_RADIUS = 0.005  # menagerie's foot contact spheres

BODY_JOINTS = G1_BODY_JOINTS  # 29, embodiment order == MuJoCo order
HAND_JOINTS = DEX3_HAND_JOINTS  # 14, embodiment order (left 7, right 7)

# Joint speed limits (rad/s) for the kinematic tracker. The menagerie model has none; these are
# conservative values below the G1's motor speed limits (simplification; SONIC tracks what it can).
_SPEED = {"hip": 12.0, "knee": 12.0, "ankle": 12.0, "waist": 8.0, "shoulder": 10.0, "elbow": 10.0, "wrist": 10.0}
BODY_VELOCITY_LIMITS = np.array(
    [next(v for k, v in _SPEED.items() if k in name) for name in BODY_JOINTS], dtype=np.float64
)
HAND_VELOCITY_LIMIT = 8.0  # rad/s per finger joint: fully closing takes ~0.15 s
MAX_BASE_SPEED = 1.0  # m/s, planar
MAX_YAW_RATE = 1.5  # rad/s

# Dex3 finger poses for hand command 0 (open) and 1 (closed), embodiment order per hand:
# thumb_0, thumb_1, thumb_2, middle_0, middle_1, index_0, index_1. Right = mirrored signs except thumb_0.
_LEFT_OPEN = np.zeros(7)
_LEFT_CLOSED = np.array([0.0, 0.6, 1.2, -1.1, -1.2, -1.1, -1.2])
_MIRROR = np.array([1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0])
HAND_OPEN = np.concatenate([_LEFT_OPEN, _LEFT_OPEN * _MIRROR])  # (14,)
HAND_CLOSED = np.concatenate([_LEFT_CLOSED, _LEFT_CLOSED * _MIRROR])  # (14,)

# Standing pose (the menagerie "stand" keyframe's body joints), embodiment order.
STAND_JOINTS = np.zeros(len(BODY_JOINTS))
for _name, _val in {
    "left_shoulder_pitch_joint": 0.2, "left_shoulder_roll_joint": 0.2, "left_elbow_joint": 1.28,
    "right_shoulder_pitch_joint": 0.2, "right_shoulder_roll_joint": -0.2, "right_elbow_joint": 1.28,
}.items():
    STAND_JOINTS[BODY_JOINTS.index(_name)] = _val
STAND_JOINTS.flags.writeable = False
STAND_HEIGHT = 0.793  # pelvis height of the stand pose with the feet on the floor (checked by FK in tests)


@dataclass(frozen=True)
class RobotConfig:
    """How the G1 spec is built."""

    lowpoly: bool = True
    lowpoly_config: assets.LowPolyConfig = assets.LowPolyConfig()
    kinematic_armature: float = 1.0e4  # kg m^2 on every robot DoF: the robot is not pushed around
    ego_fovy: float = 80.0  # degrees
    ego_pitch_deg: float = 35.0  # ego camera looks down by this much
    ego_pos: tuple[float, float, float] = (0.085, 0.0, 0.39)  # in torso_link, just ahead of the face shell
    palm_offset: tuple[float, float, float] = (0.10, 0.03, 0.0)  # in wrist_yaw_link; y sign mirrored per side
    collide_hands_only: bool = False  # if True, only hands/forearms/legs keep collision geoms

    def __post_init__(self) -> None:
        if self.kinematic_armature <= 0:
            raise ValueError(f"RobotConfig.kinematic_armature must be > 0, got {self.kinematic_armature}")
        if not 10.0 <= self.ego_fovy <= 150.0:
            raise ValueError(f"RobotConfig.ego_fovy must be in [10, 150] degrees, got {self.ego_fovy}")


def hand_pose(command: np.ndarray) -> np.ndarray:
    """(2,) hand commands in [0,1] -> (14,) finger joint targets (linear open->closed)."""
    c = np.clip(np.asarray(command, dtype=np.float64).reshape(2), 0.0, 1.0)
    w = np.repeat(c, 7)  # (14,)
    return HAND_OPEN + w * (HAND_CLOSED - HAND_OPEN)


def _camera_xyaxes(pitch_deg: float) -> list[float]:
    """Camera looking along +x of its parent, pitched down, image up ~ +z."""
    a = np.deg2rad(pitch_deg)
    right = [0.0, -1.0, 0.0]
    up = [np.sin(a), 0.0, np.cos(a)]
    return right + up


def build_robot_spec(config: RobotConfig = RobotConfig()) -> mujoco.MjSpec:
    """The G1 + Dex3 MjSpec: low-poly meshes, kinematic armature, palm sites, ego camera, named feet.

    The robot is the FIRST body of the returned spec (pelvis = body 1, as mink.ComTask expects);
    scenes are built by adding to this spec (see :func:`omega0.sim.scene.new_scene`).
    """
    spec = mujoco.MjSpec.from_file(str(assets.g1_xml_path()))
    if config.lowpoly:
        low = assets.lowpoly_meshes(config.lowpoly_config)
        for mesh in spec.meshes:
            stem = os.path.splitext(os.path.basename(mesh.file))[0]
            if stem not in low:
                raise KeyError(f"G1 mesh file {mesh.file!r} has no low-poly version in the cache")
            v, f = low[stem]
            mesh.file = ""
            mesh.uservert = v.reshape(-1).tolist()
            mesh.userface = f.reshape(-1).tolist()
    for key in list(spec.keys):
        spec.delete(key)  # keyframes would pin nq; scenes add bodies
    for sensor in list(spec.sensors):
        spec.delete(sensor)  # IMU noise is meaningless for a kinematic robot
    for light in spec.lights:
        light.castshadow = False

    robot_bodies = [b for b in spec.worldbody.find_all(mujoco.mjtObj.mjOBJ_BODY)]
    for body in robot_bodies:
        body.gravcomp = 1.0
    for joint in spec.worldbody.find_all(mujoco.mjtObj.mjOBJ_JOINT):
        joint.armature = config.kinematic_armature
        joint.frictionloss = 0.0
    feet = {"left_ankle_roll_link": "left", "right_ankle_roll_link": "right"}
    keep_prefixes = ("left_hand", "right_hand", "left_wrist", "right_wrist", "left_elbow", "right_elbow",
                     "left_knee", "right_knee", "left_ankle", "right_ankle", "left_hip_yaw", "right_hip_yaw")
    for body in robot_bodies:
        counter = 0
        for geom in list(body.geoms):
            if geom.contype == 0 and geom.conaffinity == 0:
                continue  # visual
            if body.name in feet and geom.type == mujoco.mjtGeom.mjGEOM_SPHERE:
                geom.name = f"{feet[body.name]}_foot_{counter}"
                counter += 1
            if config.collide_hands_only and not body.name.startswith(keep_prefixes):
                spec.delete(geom)
                continue
            geom.contype = ROBOT_BIT
            geom.conaffinity = 0
    for side, body_name, sign in (("left", PALM_BODIES[0], -1.0), ("right", PALM_BODIES[1], 1.0)):
        body = spec.body(body_name)
        x, y, z = config.palm_offset
        body.add_site(name=f"{side}_palm", pos=[x, sign * abs(y), z], size=[0.012, 0, 0], rgba=[0.1, 0.9, 0.1, 1],
                      group=5)
    torso = spec.body(TORSO)
    torso.add_camera(name=EGO_CAMERA, pos=list(config.ego_pos), xyaxes=_camera_xyaxes(config.ego_pitch_deg),
                     fovy=config.ego_fovy)
    return spec


@dataclass(frozen=True)
class RobotIndex:
    """Index maps of the robot inside a compiled scene model (embodiment order everywhere)."""

    base_qpos: int  # qpos address of the free joint (7 numbers: xyz, wxyz)
    base_dof: int  # dof address of the free joint (6 numbers)
    body_qpos: np.ndarray  # (29,)
    body_dof: np.ndarray  # (29,)
    hand_qpos: np.ndarray  # (14,)
    hand_dof: np.ndarray  # (14,)
    body_range: np.ndarray  # (29, 2) lower, upper
    hand_range: np.ndarray  # (14, 2)
    body_actuators: np.ndarray  # (29,) actuator id per body joint
    hand_actuators: np.ndarray  # (14,) actuator id per hand joint (the right hand's actuator order differs)
    robot_qpos: np.ndarray  # every robot qpos address (50)
    robot_dof: np.ndarray  # every robot dof address (49)
    robot_bodies: np.ndarray  # body ids of the robot subtree
    robot_geoms: np.ndarray  # geom ids on robot bodies
    foot_geoms: np.ndarray  # (8,) foot contact spheres
    palm_sites: np.ndarray  # (2,) left, right
    palm_bodies: np.ndarray  # (2,)
    pelvis: int
    torso: int
    ego_camera: int

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> RobotIndex:
        def jid(name: str) -> int:
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if i < 0:
                raise KeyError(f"robot joint {name!r} not found in the compiled scene model")
            return i

        def oid(kind: mujoco.mjtObj, name: str) -> int:
            i = mujoco.mj_name2id(model, kind, name)
            if i < 0:
                raise KeyError(f"{kind.name} {name!r} not found in the compiled scene model")
            return i

        base = jid(BASE_JOINT)
        bj = [jid(n) for n in BODY_JOINTS]
        hj = [jid(n) for n in HAND_JOINTS]
        act_of_joint = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)
                        if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT}
        for n, j in zip(BODY_JOINTS + HAND_JOINTS, bj + hj, strict=True):
            if j not in act_of_joint:
                raise KeyError(f"robot joint {n!r} has no actuator")
        pelvis = oid(mujoco.mjtObj.mjOBJ_BODY, PELVIS)
        bodies = np.array([b for b in range(model.nbody) if _is_descendant(model, b, pelvis)])
        geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] in set(bodies.tolist())])
        joints = [j for j in range(model.njnt) if model.jnt_bodyid[j] in set(bodies.tolist())]
        qpos, dof = [], []
        for j in joints:
            nq = 7 if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else 1
            nd = 6 if nq == 7 else 1
            qpos += list(range(model.jnt_qposadr[j], model.jnt_qposadr[j] + nq))
            dof += list(range(model.jnt_dofadr[j], model.jnt_dofadr[j] + nd))
        return cls(
            base_qpos=int(model.jnt_qposadr[base]),
            base_dof=int(model.jnt_dofadr[base]),
            body_qpos=model.jnt_qposadr[bj].copy(),
            body_dof=model.jnt_dofadr[bj].copy(),
            hand_qpos=model.jnt_qposadr[hj].copy(),
            hand_dof=model.jnt_dofadr[hj].copy(),
            body_range=model.jnt_range[bj].copy(),
            hand_range=model.jnt_range[hj].copy(),
            body_actuators=np.array([act_of_joint[j] for j in bj]),
            hand_actuators=np.array([act_of_joint[j] for j in hj]),
            robot_qpos=np.array(sorted(qpos)),
            robot_dof=np.array(sorted(dof)),
            robot_bodies=bodies,
            robot_geoms=geoms,
            foot_geoms=np.array([oid(mujoco.mjtObj.mjOBJ_GEOM, n) for n in FOOT_GEOMS]),
            palm_sites=np.array([oid(mujoco.mjtObj.mjOBJ_SITE, n) for n in PALM_SITES]),
            palm_bodies=np.array([oid(mujoco.mjtObj.mjOBJ_BODY, n) for n in PALM_BODIES]),
            pelvis=pelvis,
            torso=oid(mujoco.mjtObj.mjOBJ_BODY, TORSO),
            ego_camera=oid(mujoco.mjtObj.mjOBJ_CAMERA, EGO_CAMERA),
        )


def _is_descendant(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(model.body_parentid[body])
    return body == root
