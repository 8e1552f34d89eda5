"""pick_garbage: hold the trash bin in the right hand and put the three pieces of garbage
into it (a low stool, a table and a high stand hold one each), leaving the fruit alone.

Layout: a small table on the robot's right with a hand-held trash bin (a free body with a
handle bar, built here: the scene primitives' baskets are fixed), three stands of different
heights in a row to the left in a random order, one garbage item on each (kinds drawn),
a distractor apple beside one of them, and the robot's start pose.
"""

from __future__ import annotations

import json

import mujoco
import numpy as np

from omega0.sim import scene
from omega0.sim.scene import META_PREFIX, MOVABLE, Region
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import held_by_any, record, region_from, rest_height

STAGES = [
    "Stably hold the trash bin with the right hand",
    "Place the first target object into the bin",
    "Place the second target object into the bin",
    "Place the third target object into the bin",
    "Keep all target objects inside the bin with no distractor object",
]
BIN_HALF = (0.17, 0.14)  # outer half extents (x, y); the handle bar runs along x
BIN_HEIGHT = 0.16
HANDLE_RISE = 0.06  # handle bar above the rim
STAND_HEIGHTS = {"low": 0.48, "middle": 0.70, "high": 0.90}
GARBAGE = ("can", "garbage", "box")


def add_hand_bin(spec: mujoco.MjSpec, name: str, pos, yaw: float = 0.0) -> dict:
    """A free, graspable open bin with a handle bar along its x axis; returns its record."""
    sx, sy = BIN_HALF
    t = 0.008
    h = BIN_HEIGHT
    col = [0.25, 0.3, 0.3, 1.0]
    b = spec.worldbody.add_body(name=name, pos=list(pos),
                                quat=[float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))])
    b.add_freejoint(name=f"{name}_free")
    box = mujoco.mjtGeom.mjGEOM_BOX
    b.add_geom(name=f"{name}_bottom", type=box, pos=[0, 0, t / 2], size=[sx, sy, t / 2], rgba=col, mass=0.08, **MOVABLE)
    for s in (-1, 1):
        b.add_geom(name=f"{name}_wx{'ab'[s > 0]}", type=box, pos=[s * (sx - t / 2), 0, h / 2], size=[t / 2, sy, h / 2],
                   rgba=col, mass=0.04, **MOVABLE)
        b.add_geom(name=f"{name}_wy{'ab'[s > 0]}", type=box, pos=[0, s * (sy - t / 2), h / 2], size=[sx, t / 2, h / 2],
                   rgba=col, mass=0.04, **MOVABLE)
        b.add_geom(name=f"{name}_post{'ab'[s > 0]}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                   fromto=[s * (sx - t / 2), 0, h - 0.01, s * (sx - t / 2), 0, h + HANDLE_RISE], size=[0.006, 0, 0],
                   rgba=[0.6, 0.6, 0.62, 1], mass=0.01, **MOVABLE)
    b.add_geom(name=f"{name}_handle", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
               fromto=[-(sx - t / 2), 0, h + HANDLE_RISE, sx - t / 2, 0, h + HANDLE_RISE], size=[0.008, 0, 0],
               rgba=[0.6, 0.6, 0.62, 1], mass=0.02, **MOVABLE)
    spec.add_text(name=f"{META_PREFIX}:graspable:{name}", data=json.dumps({}))
    inside = Region(f"{name}_inside", (0.0, 0.0, h / 2 + 0.015), (sx - t, sy - t, h / 2 + 0.02), body=name)
    return {"name": name, "body": name, "handle_geom": f"{name}_handle", "inside": record(inside),
            "height": h, "handle_rise": HANDLE_RISE}


class PickGarbage(Task):
    name = "pick_garbage"
    stages = STAGES
    time_limit_s = 90.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        x_front = float(0.55 + rng.uniform(-0.04, 0.04))
        side_h = float(rng.uniform(0.60, 0.64))
        y_bin = float(-0.75 + rng.uniform(-0.05, 0.05))
        bin_table = scene.add_table(spec, "bin_table", (x_front + 0.2, y_bin), size=(0.4, 0.4), height=side_h)
        bin_rec = add_hand_bin(spec, "bin", (x_front + 0.16 + rng.uniform(-0.02, 0.02), y_bin, side_h + 0.001))
        order = [str(k) for k in rng.permutation(list(STAND_HEIGHTS))]
        kinds = [str(k) for k in rng.permutation(list(GARBAGE))]
        stands, items, stand_y, stand_h = [], [], [], []
        for i, (level, kind) in enumerate(zip(order, kinds, strict=True)):
            y = float(-0.05 + 0.80 * i + rng.uniform(-0.04, 0.04))
            h = STAND_HEIGHTS[level] + float(rng.uniform(-0.02, 0.02))
            stands.append(record(scene.add_table(spec, f"stand{i}", (x_front + 0.2, y), size=(0.4, 0.36), height=h)))
            pos = (x_front + float(rng.uniform(0.12, 0.17)), y + float(rng.uniform(-0.05, 0.03)), h + rest_height(kind))
            items.append(record(scene.add_item(spec, f"garbage{i}", kind, pos, yaw=float(rng.uniform(-0.5, 0.5)))))
            stand_y.append(y)
            stand_h.append(h)
        # The distractor apple sits beside one of the garbage items, on its far (left) side.
        k = int(rng.integers(0, 3))
        d_pos = (x_front + float(rng.uniform(0.14, 0.2)), stand_y[k] + 0.15, stand_h[k] + rest_height("apple"))
        distractor = scene.add_item(spec, "distractor", "apple", d_pos)
        start = (float(x_front - rng.uniform(0.55, 0.85)), float(y_bin + rng.uniform(0.05, 0.25)),
                 float(rng.uniform(-0.25, 0.25)))
        return Layout(self.name, start,
                      records={"bin": bin_rec, "bin_table": record(bin_table), "stands": stands, "garbage": items,
                               "distractor": record(distractor)},
                      params={"order": order, "kinds": kinds, "stand_y": stand_y, "stand_height": stand_h,
                              "distractor_near": k, "bin_table_height": side_h})

    def instruction(self, layout: Layout) -> str:
        names = {"can": "the can", "garbage": "the paper ball", "box": "the small box"}
        items = [names[i["kind"]] for i in layout.records["garbage"]]
        return (f"Hold the trash bin in your right hand and put {items[0]}, {items[1]} and {items[2]} into it; "
                "leave the apple where it is.")

    def check(self, world, layout: Layout) -> list[bool]:
        inside = region_from(layout.records["bin"]["inside"])
        n = sum(world.in_region(inside, world.body_pos(g["body"])) and not held_by_any(world, g["body"])
                for g in layout.records["garbage"])
        distractor_in = world.in_region(inside, world.body_pos("distractor"))
        return [world.held_object("right") == "bin", n >= 1, n >= 2, n >= 3, n >= 3 and not distractor_in]
