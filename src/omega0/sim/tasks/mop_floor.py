"""mop_floor: take the mop from its stand and mop the black water stains off the floor.

Layout: a target floor region ahead of the robot with two or three black stains spread across
it, a mop standing upright in a floor holder (two U-clips open toward the robot) at the region's
front right, a bucket beside the holder (the distractor), and the robot's start pose. A stain
is cleaned by the World when a wiper (the mop's head) slides over it close to the floor
(``World.stain``: 1 dirty .. 0 clean).
"""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.scene import Region
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import body_speed, held_by_any, record, region_from

STAGES = [
    "Correctly grasp the mop",
    "Make effective mopping contact with the target region",
    "Remove all specified black water stains",
]
BLACK = (0.04, 0.04, 0.05, 0.92)
REGION_HALF = (0.22, 0.36)  # m: the target region's half extents (x, y)
CLIPS = (0.45, 0.95)  # m: the holder's clips, below and above where a hand takes the pole
MOP_SPEED = 0.03  # m/s: the head moves at least this fast while mopping


class MopFloor(Task):
    name = "mop_floor"
    stages = STAGES
    time_limit_s = 60.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        tx, ty = float(1.0 + rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.10, 0.10))
        target = Region("mop_target", (tx, ty, 0.03), (REGION_HALF[0], REGION_HALF[1], 0.03))
        n = int(rng.integers(2, 4))
        ys = np.sort(rng.uniform(-0.12, 0.12, size=n)) + np.linspace(-0.16, 0.16, n)  # spread: no overlaps
        stains = []
        for i, y in enumerate(ys):
            sx = tx + float(rng.uniform(-0.10, 0.10))
            stains.append(scene.add_stain(spec, f"stain{i}", (sx, ty + float(y), 0.0),
                                          radius=float(rng.uniform(0.05, 0.07)), rgba=BLACK))
        mx, my = tx - 0.55 + float(rng.uniform(-0.05, 0.05)), ty - 0.58 + float(rng.uniform(-0.04, 0.04))
        holder = scene.add_tool_holder(spec, "mop_holder", (mx, my), clips=CLIPS, gap=0.014)
        mop = scene.add_tool(spec, "mop", "mop", (mx, my, 0.0))
        bucket = scene.add_basket(spec, "bucket", (mx + float(rng.uniform(-0.05, 0.05)),
                                                   my - float(rng.uniform(0.45, 0.52))),
                                  size=(0.3, 0.28), height=0.28, rgba=(0.2, 0.35, 0.75, 1.0))
        start = (float(tx - 1.25 + rng.uniform(-0.10, 0.10)), float(ty - 0.2 + rng.uniform(-0.15, 0.15)),
                 float(rng.uniform(-0.30, 0.30)))
        return Layout(self.name, start,
                      records={"target": record(target), "stains": [record(s) for s in stains], "mop": record(mop),
                               "holder": record(holder), "distractor": record(bucket)},
                      params={"num_stains": n, "target_xy": [tx, ty]})

    def instruction(self, layout: Layout) -> str:
        n = layout.params["num_stains"]
        return f"Take the mop from its stand and mop the {n} black water stains off the floor."

    def check(self, world, layout: Layout) -> list[bool]:
        levels = [world.stain(s["name"]) for s in layout.records["stains"]]
        held = held_by_any(world, "mop")
        head = world.geom_pos(layout.records["mop"]["geom"])
        # The head (its centre within the World's wiping height of the floor) moves over the region.
        region = region_from(layout.records["target"])
        over = bool(np.all(np.abs(head[:2] - np.asarray(region.center[:2])) <= np.asarray(region.half_size[:2])))
        low = head[2] < world.config.wipe_height
        mopping = held and over and low and body_speed(world, "mop") > MOP_SPEED
        return [held, mopping, all(lv <= 0.0 for lv in levels)]
