"""retrieve_from_fridge: open the fridge, move both fruits into the fruit basket on the left,
close the fridge.

Layout: a fridge ahead of the robot (door hinged on its left edge, seen from the front), two
fruits on its middle shelf (kinds drawn), a fruit basket on a table behind-left of the
robot, a distractor on the fridge shelf's back, and the robot's start pose.

The door opens outward for positive hinge angles (:func:`omega0.sim.scene.add_appliance`); a
test checks the direction.
"""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import REST_SPEED, body_speed, held_by_any, record, region_from, rest_height

STAGES = [
    "Open the refrigerator door",
    "Place the first fruit into the left fruit basket",
    "Place the second fruit into the left fruit basket",
    "Keep both fruits stably inside the fruit basket",
    "Fully close the refrigerator door",
]
FRIDGE_SIZE = (0.55, 0.6, 1.5)
OPEN = 1.2  # rad: the door counts as open beyond this
CLOSED = 0.04  # rad: fully closed below this
FRUITS = ("apple", "orange", "banana")  # no pear: an upright ellipsoid tips over and rolls


class RetrieveFromFridge(Task):
    name = "retrieve_from_fridge"
    stages = STAGES
    time_limit_s = 90.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        fx, fy = float(1.0 + rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.10, 0.10))
        fridge = scene.add_appliance(spec, "fridge", "fridge", pos=(fx, fy), yaw=0.0, size=FRIDGE_SIZE,
                                     door_range=(0.0, 1.75))
        dx, dy, _ = (s / 2 for s in FRIDGE_SIZE)
        kinds = [str(k) for k in rng.choice(FRUITS, size=2, replace=False)]
        shelf_top = 0.85 + 0.01
        fruits = []
        for i, (kind, y) in enumerate(zip(kinds, (0.09, -0.12), strict=True)):
            px = fx - dx + float(rng.uniform(0.10, 0.15))
            py = fy + y + float(rng.uniform(-0.02, 0.02))
            fruits.append(scene.add_item(spec, f"fruit{i}", kind, (px, py, shelf_top + rest_height(kind))))
        distractor = scene.add_item(spec, "distractor", "bottle", (fx + dx - 0.12, fy + rng.uniform(-0.15, 0.15),
                                                                    shelf_top + rest_height("bottle")))
        t_h = float(rng.uniform(0.66, 0.72))
        table_xy = (float(fx - dx - rng.uniform(1.05, 1.25)), float(fy + rng.uniform(0.85, 1.05)))
        table = scene.add_table(spec, "basket_table", table_xy, size=(0.5, 0.6), height=t_h)
        basket = scene.add_basket(spec, "basket", table_xy, size=(0.34, 0.28), height=0.10, base_z=t_h)
        start = (float(fx - dx - rng.uniform(0.9, 1.2)), float(fy - 0.25 + rng.uniform(-0.15, 0.15)),
                 float(rng.uniform(-0.3, 0.3)))
        return Layout(self.name, start,
                      records={"fridge": record(fridge), "fruits": [record(f) for f in fruits],
                               "basket": record(basket), "table": record(table), "distractor": record(distractor)},
                      params={"kinds": kinds, "fridge_xy": [fx, fy], "table_height": t_h})

    def instruction(self, layout: Layout) -> str:
        a, b = layout.params["kinds"]
        return f"Open the fridge, put the {a} and the {b} into the fruit basket on the left, then close the fridge."

    def check(self, world, layout: Layout) -> list[bool]:
        angle = world.joint_pos(layout.records["fridge"]["joint"])
        inside = region_from(layout.records["basket"]["regions"]["inside"])
        placed = [world.in_region(inside, world.body_pos(f["body"])) and not held_by_any(world, f["body"])
                  for f in layout.records["fruits"]]
        resting = all(p and body_speed(world, f["body"]) < REST_SPEED
                      for p, f in zip(placed, layout.records["fruits"], strict=True))
        return [angle > OPEN, sum(placed) >= 1, sum(placed) >= 2, resting, angle < CLOSED]
