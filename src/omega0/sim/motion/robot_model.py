"""The robot-only kinematic model the whole-body IK solves on.

It is the menagerie G1 + Dex3 with the palm sites SIM-CORE's robot builder adds (same offsets,
from :class:`omega0.sim.robot.RobotConfig`, so they are the grasp points the World checks) and
every geom but the foot contact spheres dropped: the IK needs
kinematics only, and loading stays fast. The foot contact spheres are measured first, to know
how high a foot site sits when the foot is flat on the floor.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from omega0.sim.assets import g1_xml_path
from omega0.sim.robot import FOOT_RADIUS, PALM_SITES as _PALM, RobotConfig, STAND_HEIGHT, STAND_JOINTS

PALM_SITES = {"left_palm": _PALM[0], "right_palm": _PALM[1]}
FOOT_SITES = {"left_foot": "left_foot", "right_foot": "right_foot"}


@functools.lru_cache(maxsize=1)
def _compiled() -> tuple[str, float]:
    spec = _robot_spec()
    # Foot-site height above the floor with the foot flat: from the stand pose, where the
    # lowest foot contact sphere touches the floor.
    for body in spec.bodies:
        for geom in list(body.geoms):
            is_foot = body.name.endswith("ankle_roll_link") and geom.type == mujoco.mjtGeom.mjGEOM_SPHERE
            if is_foot:
                geom.name = f"{body.name.split('_')[0]}_foot_{len([g for g in body.geoms if g.name])}"
            else:
                spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    for cam in list(spec.cameras):
        spec.delete(cam)
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[0:3] = (0.0, 0.0, STAND_HEIGHT)
    data.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    for name, val in zip(_body_joint_names(), STAND_JOINTS):
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = val
    mujoco.mj_kinematics(model, data)
    feet = [g for g in range(model.ngeom) if model.geom(g).name.startswith("left_foot_")]
    lowest = min(data.geom_xpos[g][2] - model.geom_size[g][0] for g in feet)
    site_z = data.site(FOOT_SITES["left_foot"]).xpos[2] - lowest
    return spec.to_xml(), float(site_z)


def _robot_spec() -> mujoco.MjSpec:
    """The menagerie G1 with SIM-CORE's palm sites (same offsets as :class:`RobotConfig`)."""
    spec = mujoco.MjSpec.from_file(str(g1_xml_path()))
    for key in list(spec.keys):
        spec.delete(key)
    x, y, z = RobotConfig().palm_offset
    for side, sign in (("left", -1.0), ("right", 1.0)):
        spec.body(f"{side}_wrist_yaw_link").add_site(name=PALM_SITES[f"{side}_palm"], pos=[x, sign * abs(y), z])
    return spec


def _body_joint_names() -> tuple[str, ...]:
    from omega0.embodiment import G1_BODY_JOINTS

    return G1_BODY_JOINTS


def load_robot_model() -> mujoco.MjModel:
    """A fresh kinematic-only MjModel of the G1 (free base, 29 body + 14 hand joints)."""
    return mujoco.MjModel.from_xml_string(_compiled()[0])


def foot_site_height() -> float:
    """Height of a foot site above the floor when that foot is flat on it (m)."""
    return _compiled()[1]


__all__ = ["PALM_SITES", "FOOT_SITES", "FOOT_RADIUS", "load_robot_model", "foot_site_height"]
