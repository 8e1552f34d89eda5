"""clean_bed: take the brush and the dustpan, sweep the paper balls on the bed into the dustpan,
turn to the basket on the left and dump them into it.

Layout: a bed ahead of the robot; on it, near its front edge, a dustpan on the left (its open
side facing right, toward the balls), three paper balls in a row to its right and a hand brush
further right; a basket on a low stool to the robot's left; and the robot's start pose. The
dustpan and the brush are built here (the scene's tools have no upright handle): each has a
short post with a T-bar on top that a hand takes from above, the dustpan's over its back wall,
the brush's over its bristle block, so the hands stay clear of the balls.

Everything moves by physics: the held brush's block pushes the balls (light spheres with rolling
resistance, like crumpled paper) across the mattress and over the dustpan's thin floor, the
carried dustpan holds them by its walls, and tilting it pours them out into the basket.

SIMPLIFICATION (stated): the brush is a rigid block (no bristles) welded to the hand like every
grasp (:mod:`omega0.sim.world`); the paper balls are rigid spheres.
"""

from __future__ import annotations

import json

import mujoco
import numpy as np

from omega0.data.rotations import wrap_angle
from omega0.sim import scene
from omega0.sim.scene import META_PREFIX, MOVABLE, Region
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import held_by_any, record, region_from, resting_in

STAGES = [
    "Correctly obtain the brush and dustpan",
    "Sweep all paper balls on the bed into the dustpan",
    "Turn toward the left basket while carrying the paper balls",
    "Dump all paper balls into the basket",
]
NUM_BALLS = 3
BALL_RADIUS = 0.022
BALL_MASS = 0.008
BALL_RGBA = (0.93, 0.92, 0.86, 1.0)
# Crumpled paper does not roll far: rolling resistance (m) well above a smooth ball's.
BALL_FRICTION = (0.8, 0.01, 0.01)
PAN_HALF = (0.165, 0.11)  # dustpan floor half extents (x: across the opening, y: depth)
PAN_WALL = 0.06  # m: wall height
PAN_FLOOR = 0.004  # m: floor thickness (a ball rolls over its lip)
PAN_WALL_T = 0.006  # m: wall thickness
PAN_GRIP = 0.18  # m: the T-bar's height above the dustpan's floor
BRUSH_HALF = (0.12, 0.025, 0.02)  # bristle block half extents (long along x)
BRUSH_GRIP = 0.16  # m: the T-bar's height above the block's bottom
STOOL_H = 0.35
BASKET = dict(size=(0.40, 0.34), height=0.18)
FACING = 0.8  # rad: the heading is "toward the basket" within this of the direction to it (the dustpan, held on
# the left, is over the basket when the basket is ~30 deg left of the heading; the start faces ~90 deg away)
LIFTED = 0.04  # m: the dustpan's floor this far above the mattress counts as carried


def _meta_graspable(spec, name: str) -> None:
    spec.add_text(name=f"{META_PREFIX}:graspable:{name}", data=json.dumps({}))


def _quat(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def add_dustpan(spec: mujoco.MjSpec, name: str, pos, yaw: float = 0.0) -> dict:
    """A free, graspable dustpan: a thin floor, walls on three sides (open toward -y of its frame),
    a post rising from the back wall with a T-bar along x on top. ``pos`` is the floor's bottom centre."""
    sx, sy = PAN_HALF
    t, h = PAN_WALL_T, PAN_WALL
    col = [0.85, 0.25, 0.2, 1.0]
    box, cap = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE
    b = spec.worldbody.add_body(name=name, pos=list(pos), quat=_quat(yaw))
    b.add_freejoint(name=f"{name}_free")
    b.add_geom(name=f"{name}_floor", type=box, pos=[0, 0, PAN_FLOOR / 2], size=[sx, sy, PAN_FLOOR / 2], rgba=col,
               mass=0.06, **MOVABLE)
    b.add_geom(name=f"{name}_back", type=box, pos=[0, sy - t / 2, h / 2], size=[sx, t / 2, h / 2], rgba=col, mass=0.03,
               **MOVABLE)
    for s in (-1, 1):
        b.add_geom(name=f"{name}_side{'ab'[s > 0]}", type=box, pos=[s * (sx - t / 2), 0, h / 2], size=[t / 2, sy,
                                                                                                       h / 2],
                   rgba=col, mass=0.02, **MOVABLE)
    grey = [0.3, 0.3, 0.32, 1.0]
    b.add_geom(name=f"{name}_post", type=cap, fromto=[0, sy + 0.01, h, 0, sy + 0.01, PAN_GRIP], size=[0.009, 0, 0],
               rgba=grey, mass=0.02, **MOVABLE)
    b.add_geom(name=f"{name}_bar", type=cap, fromto=[-0.05, sy + 0.01, PAN_GRIP, 0.05, sy + 0.01, PAN_GRIP],
               size=[0.01, 0, 0], rgba=grey, mass=0.02, **MOVABLE)
    _meta_graspable(spec, name)
    inside = Region(f"{name}_inside", (0.0, -0.005, (PAN_WALL + 0.01) / 2), (sx - t, sy - 0.005 - t / 2,
                                                                             (PAN_WALL + 0.01) / 2),
                    body=name)
    return {"name": name, "body": name, "bar_geom": f"{name}_bar", "inside": record(inside),
            "bar": [0.0, sy + 0.01, PAN_GRIP], "half": [sx, sy], "wall": h}


def add_brush(spec: mujoco.MjSpec, name: str, pos, yaw: float = 0.0) -> dict:
    """A free, graspable hand brush: a bristle block (long along x) with a post and a T-bar on top.
    ``pos`` is the block's bottom centre."""
    bx, by, bz = BRUSH_HALF
    b = spec.worldbody.add_body(name=name, pos=list(pos), quat=_quat(yaw))
    b.add_freejoint(name=f"{name}_free")
    b.add_geom(name=f"{name}_block", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, bz], size=[bx, by, bz],
               rgba=[0.9, 0.8, 0.3, 1.0], mass=0.08, **MOVABLE)
    blue = [0.2, 0.2, 0.6, 1.0]
    b.add_geom(name=f"{name}_post", type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 2 * bz, 0, 0, BRUSH_GRIP],
               size=[0.009, 0, 0], rgba=blue, mass=0.02, **MOVABLE)
    b.add_geom(name=f"{name}_bar", type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[-0.05, 0, BRUSH_GRIP, 0.05, 0,
                                                                               BRUSH_GRIP],
               size=[0.01, 0, 0], rgba=blue, mass=0.02, **MOVABLE)
    _meta_graspable(spec, name)
    return {"name": name, "body": name, "block_geom": f"{name}_block", "bar_geom": f"{name}_bar",
            "bar": [0.0, 0.0, BRUSH_GRIP], "half": list(BRUSH_HALF)}


def add_paper_ball(spec: mujoco.MjSpec, name: str, pos) -> dict:
    """A light sphere (not graspable: it is swept, not picked)."""
    b = spec.worldbody.add_body(name=name, pos=list(pos))
    b.add_freejoint(name=f"{name}_free")
    b.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[BALL_RADIUS, 0, 0], rgba=list(BALL_RGBA),
               mass=BALL_MASS, friction=list(BALL_FRICTION), condim=6, **MOVABLE)
    return {"name": name, "body": name, "geom": f"{name}_geom", "radius": BALL_RADIUS}


def heading_error(world, target_xy) -> float:
    """|angle| between the robot's heading and the direction from the pelvis to a point."""
    x, y, yaw, _ = world.base_pose()
    want = np.arctan2(target_xy[1] - y, target_xy[0] - x)
    return float(abs(wrap_angle(want - yaw)))


class CleanBed(Task):
    name = "clean_bed"
    stages = STAGES
    time_limit_s = 90.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        bed_h = float(rng.uniform(0.50, 0.55))
        bed_xy = (float(1.6 + rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.1, 0.1)))
        bed = scene.add_bed(spec, "bed", bed_xy, size=(2.0, 1.4), height=bed_h)
        edge = bed_xy[0] - 1.0
        surface = bed_h  # the mattress top
        # The dustpan on the left, open toward the balls (-y); the sweep line runs along y through it.
        pan_x = edge + float(rng.uniform(0.22, 0.26))
        pan_y = float(rng.uniform(0.05, 0.20))
        pan_yaw = float(rng.uniform(-0.06, 0.06))
        dustpan = add_dustpan(spec, "dustpan", (pan_x, pan_y, surface + 0.001), yaw=pan_yaw)
        lip = pan_y - PAN_HALF[1]
        # Three balls in a row to the right of the opening, at least 7 cm apart.
        gaps = rng.uniform(0.07, 0.13, size=NUM_BALLS)
        ys = lip - 0.06 - np.cumsum(gaps) + gaps[0]
        balls = []
        for i, y in enumerate(ys):
            p = (pan_x + float(rng.uniform(-0.03, 0.03)), float(y), surface + BALL_RADIUS + 0.001)
            balls.append(add_paper_ball(spec, f"paper_ball{i}", p))
        # The brush further right, nearer the edge.
        brush_xy = (edge + float(rng.uniform(0.12, 0.16)), float(ys[-1] - rng.uniform(0.22, 0.30)))
        brush = add_brush(spec, "brush", (brush_xy[0], brush_xy[1], surface + 0.001), yaw=float(rng.uniform(-0.1, 0.1)))
        # The basket on a stool to the robot's left (beside the bed's front edge).
        bxy = (float(edge - rng.uniform(0.35, 0.45)), float(pan_y + rng.uniform(0.70, 0.85)))
        stool = scene.add_table(spec, "stool", bxy, size=(0.42, 0.38), height=STOOL_H, rgba=(0.5, 0.5, 0.55, 1.0))
        basket = scene.add_basket(spec, "basket", bxy, base_z=STOOL_H, rgba=(0.93, 0.93, 0.92, 1.0), **BASKET)
        start = (float(edge - rng.uniform(0.6, 0.9)), float(rng.uniform(-0.25, 0.1)), float(rng.uniform(-0.3, 0.3)))
        return Layout(self.name, start,
                      records={"bed": record(bed), "dustpan": dustpan, "brush": brush, "balls": balls,
                               "basket": record(basket), "stool": record(stool)},
                      params={"bed_height": bed_h, "bed_edge": edge, "num_balls": NUM_BALLS, "basket_xy": list(bxy)})

    def instruction(self, layout: Layout) -> str:
        n = layout.params["num_balls"]
        return (f"Take the brush and the dustpan, sweep the {n} paper balls on the bed into the dustpan, "
                "then turn to the basket on the left and dump them into it.")

    def check(self, world, layout: Layout) -> list[bool]:
        pan = region_from(layout.records["dustpan"]["inside"])
        basket = layout.records["basket"]["regions"]["inside"]
        balls = [b["body"] for b in layout.records["balls"]]
        hands = {world.held_object("left"), world.held_object("right")}
        obtained = hands == {"brush", "dustpan"}
        in_pan = all(world.in_region(pan, world.body_pos(b)) for b in balls)
        carried = held_by_any(world, "dustpan") and \
            world.body_pos("dustpan")[2] > layout.params["bed_height"] + LIFTED
        facing = heading_error(world, world.body_pos("basket")[:2]) < FACING
        return [bool(obtained), bool(in_pan), bool(in_pan and carried and facing),
                all(resting_in(world, b, basket) for b in balls)]
