"""Checker and layout helpers shared by the tasks (all computed from simulator state)."""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.scene import Region

REST_SPEED = 0.05  # m/s: an object slower than this is at rest


def region_from(d: dict | Region) -> Region:
    """A Region back from its layout record (a dict after JSON) or as is."""
    if isinstance(d, Region):
        return d
    return Region(d["name"], tuple(d["center"]), tuple(d["half_size"]), d.get("body"))


def held_by_any(world, body: str) -> bool:
    return body in (world.held_object("left"), world.held_object("right"))


def body_speed(world, body: str) -> float:
    """Linear speed (m/s) of a free body."""
    import mujoco  # lazy: the sim extra (MuJoCo)

    vel = np.zeros(6)
    m, d = world.model, world.data
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, m.body(body).id, vel, 0)
    return float(np.linalg.norm(vel[3:]))


def resting_in(world, body: str, region: Region | dict) -> bool:
    """The body is inside the region, released and at rest."""
    return (world.in_region(region_from(region), world.body_pos(body)) and not held_by_any(world, body)
            and body_speed(world, body) < REST_SPEED)


def above_opening(world, point, region: Region | dict, margin: float = 0.01, height: float = 0.30) -> bool:
    """The point is over the region's footprint (shrunk by margin), between its top and top + height."""
    r = region_from(region)
    c, rot = world.region_pose(r)
    local = rot.T @ (np.asarray(point, dtype=np.float64) - c)
    half = np.asarray(r.half_size)
    return bool(np.all(np.abs(local[:2]) <= half[:2] - margin) and half[2] - 0.05 <= local[2] <= half[2] + height)


def region_world_center(world, region: Region | dict) -> np.ndarray:
    c, _ = world.region_pose(region_from(region))
    return c


def local_to_world(origin_xy, yaw: float, local) -> np.ndarray:
    """A point given in a frame at (x, y, yaw) on the floor -> world (x, y[, z])."""
    local = np.asarray(local, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.array([origin_xy[0] + c * local[0] - s * local[1], origin_xy[1] + s * local[0] + c * local[1]])
    return np.concatenate([out, local[2:]])


def record(obj) -> dict:
    """A scene record (frozen dataclass) as a plain dict for the layout."""
    out = {}
    for k in obj.__dataclass_fields__:
        v = getattr(obj, k)
        if hasattr(v, "__dataclass_fields__"):
            v = record(v)
        elif isinstance(v, dict):
            v = {kk: record(vv) if hasattr(vv, "__dataclass_fields__") else vv for kk, vv in v.items()}
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out


# How far each item kind's centre sits above the surface it rests on (from its size).
_REST_AXIS = {"apple": 0, "orange": 0, "banana": 0, "pear": 2, "box": 2, "cup": 1, "bottle": 1, "garbage": 2,
              "can": 1, "towel": 2, "cloth": 2}


def rest_height(kind: str, size=None) -> float:
    """Centre height above a supporting surface for an item of a scene kind (default sizes)."""
    if kind not in _REST_AXIS:
        raise KeyError(f"rest_height: unknown item kind {kind!r}; known: {sorted(_REST_AXIS)}")
    if size is None:
        size = scene._ITEM_KINDS[kind][1]  # the scene's default size of that kind
    return float(size[_REST_AXIS[kind]]) + 0.001
