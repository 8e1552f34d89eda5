"""The robot-only kinematic model the whole-body IK solves on.

It is SIM-CORE's G1 + Dex3 spec (:func:`omega0.sim.robot.build_robot_spec`: the same palm
sites the World's grasp checks, the same named foot contact spheres) with every other geom,
the meshes and the cameras dropped: the IK needs kinematics only, and loading stays fast.
The foot spheres are kept to measure how high a foot site sits when the foot is flat.
"""

from __future__ import annotations

import functools

import mujoco

from omega0.embodiment import G1_BODY_JOINTS
from omega0.sim.robot import FOOT_GEOMS, STAND_HEIGHT, STAND_JOINTS, RobotConfig, build_robot_spec
from omega0.sim.robot import PALM_SITES as _PALM

PALM_SITES = {"left_palm": _PALM[0], "right_palm": _PALM[1]}
FOOT_SITES = {"left_foot": "left_foot", "right_foot": "right_foot"}


def kinematic_spec() -> mujoco.MjSpec:
    """A new spec of the G1 + Dex3 with only the foot contact spheres left of its geoms, no meshes
    and no cameras (add sites to it before compiling)."""
    spec = build_robot_spec(RobotConfig(lowpoly=False))
    for geom in list(spec.geoms):
        if geom.name not in FOOT_GEOMS:
            spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    for cam in list(spec.cameras):
        spec.delete(cam)
    return spec


@functools.lru_cache(maxsize=1)
def _compiled() -> tuple[str, float]:
    spec = kinematic_spec()
    model = spec.compile()
    # Foot-site height above the floor with the foot flat: in the stand pose the lowest foot
    # contact sphere touches the floor.
    data = mujoco.MjData(model)
    data.qpos[0:3] = (0.0, 0.0, STAND_HEIGHT)
    data.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    for name, val in zip(G1_BODY_JOINTS, STAND_JOINTS, strict=True):
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = val
    mujoco.mj_kinematics(model, data)
    feet = [model.geom(n).id for n in FOOT_GEOMS if n.startswith("left_")]
    lowest = min(data.geom_xpos[g][2] - model.geom_size[g][0] for g in feet)
    site_z = data.site(FOOT_SITES["left_foot"]).xpos[2] - lowest
    return spec.to_xml(), float(site_z)


def load_robot_model() -> mujoco.MjModel:
    """A fresh kinematic-only MjModel of the G1 (free base, 29 body + 14 hand joints)."""
    return mujoco.MjModel.from_xml_string(_compiled()[0])


def foot_site_height() -> float:
    """Height of a foot site above the floor when that foot is flat on it (m)."""
    return _compiled()[1]
