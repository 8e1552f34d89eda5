"""put_clothes_into_bucket: take the yellow cloth from the bed and put it into the white
basket on the right.

Layout: a bed ahead of the robot with the yellow cloth near its edge and a blue towel
(distractor) further in, two white baskets on low stools — one to the robot's right (the
target) and one to its left — and the robot's start pose.
"""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import above_opening, held_by_any, record, rest_height, resting_in

STAGES = [
    "Correctly grasp the yellow cloth on the bed",
    "Transport the yellow cloth above the right white basket",
    "Place the yellow cloth completely into the white basket",
]
WHITE = (0.93, 0.93, 0.92, 1.0)
STOOL_H = 0.35
BASKET = dict(size=(0.36, 0.30), height=0.18)


class PutClothesIntoBucket(Task):
    name = "put_clothes_into_bucket"
    stages = STAGES
    time_limit_s = 60.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        bed_h = float(rng.uniform(0.50, 0.55))
        bed_xy = (float(1.6 + rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.2, 0.2)))
        bed = scene.add_bed(spec, "bed", bed_xy, size=(2.0, 1.4), height=bed_h)
        edge = bed_xy[0] - 1.0
        cloth_xy = (edge + float(rng.uniform(0.14, 0.20)), float(rng.uniform(-0.25, 0.25)))
        cloth = scene.add_item(spec, "cloth", "cloth", (cloth_xy[0], cloth_xy[1], bed_h + rest_height("cloth")),
                               yaw=float(rng.uniform(-0.5, 0.5)))
        towel = scene.add_item(spec, "towel", "towel",
                               (edge + float(rng.uniform(0.45, 0.6)), float(rng.uniform(-0.4, 0.4)),
                                                         bed_h + rest_height("towel")))
        baskets = {}
        for side, sgn in (("right", -1.0), ("left", 1.0)):
            xy = (float(rng.uniform(0.0, 0.25)), float(sgn * rng.uniform(0.85, 1.0)))
            scene.add_table(spec, f"stool_{side}", xy, size=(0.4, 0.4), height=STOOL_H, rgba=(0.5, 0.5, 0.55, 1.0))
            baskets[side] = record(scene.add_basket(spec, f"basket_{side}", xy, base_z=STOOL_H, rgba=WHITE, **BASKET))
        start = (float(edge - rng.uniform(0.6, 0.9)), float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.3, 0.3)))
        return Layout(self.name, start,
                      records={"bed": record(bed), "cloth": record(cloth), "towel": record(towel), "baskets": baskets},
                      params={"bed_height": bed_h, "bed_edge": edge})

    def instruction(self, layout: Layout) -> str:
        return "Pick up the yellow cloth from the bed and put it into the white basket on the right."

    def check(self, world, layout: Layout) -> list[bool]:
        inside = layout.records["baskets"]["right"]["regions"]["inside"]
        cloth = world.body_pos("cloth")
        return [held_by_any(world, "cloth"),
                held_by_any(world, "cloth") and above_opening(world, cloth, inside, height=0.35),
                resting_in(world, "cloth", inside)]
