"""pick_and_place: pick the apple from the table and put it into the fruit basket.

Layout (all drawn from the rng): a table ahead of the robot (position, height), the apple
near the table's front edge on one side, the fruit basket on the other side (mirrored at
random, so either hand is used), a distractor fruit at the back of the table, and the
robot's start pose (0.4-0.8 m before the table, heading jittered).
"""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import above_opening, held_by_any, local_to_world, record, rest_height, resting_in

STAGES = [
    "Correctly grasp the apple",
    "Transport the apple to the fruit-basket opening",
    "Release the apple and keep it inside the fruit basket",
]


class PickAndPlace(Task):
    name = "pick_and_place"
    stages = STAGES
    time_limit_s = 40.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        table_xy = (0.85 + rng.uniform(-0.05, 0.05), rng.uniform(-0.10, 0.10))
        height = float(rng.uniform(0.72, 0.78))
        depth, width = 0.6, 1.2
        table = scene.add_table(spec, "table", table_xy, size=(depth, width), height=height)
        side = "right" if rng.random() < 0.5 else "left"
        sgn = -1.0 if side == "right" else 1.0  # apple on the hand's side
        front = -depth / 2
        apple_local = (front + rng.uniform(0.12, 0.20), sgn * rng.uniform(0.12, 0.30))
        basket_local = (front + rng.uniform(0.17, 0.22), -sgn * rng.uniform(0.12, 0.30))
        apple_xy = local_to_world(table_xy, 0.0, apple_local)
        basket_xy = local_to_world(table_xy, 0.0, basket_local)
        apple = scene.add_item(spec, "apple", "apple", (apple_xy[0], apple_xy[1], height + 0.041),
                               yaw=rng.uniform(-np.pi, np.pi))
        basket = scene.add_basket(spec, "basket", (basket_xy[0], basket_xy[1]), size=(0.26, 0.22), height=0.10,
                                  base_z=height, rgba=(0.62, 0.45, 0.25, 1.0))
        kind = str(rng.choice(["orange", "banana", "cup"]))
        dis_xy = local_to_world(table_xy, 0.0, (front + rng.uniform(0.40, 0.50), rng.uniform(-0.4, 0.4)))
        distractor = scene.add_item(spec, "distractor", kind, (dis_xy[0], dis_xy[1], height + rest_height(kind)),
                                    yaw=rng.uniform(-np.pi, np.pi))
        start = (float(table_xy[0] + front - rng.uniform(0.40, 0.80)), float(rng.uniform(-0.20, 0.20)),
                 float(rng.uniform(-0.30, 0.30)))
        return Layout(self.name, start,
                      records={"table": record(table), "apple": record(apple), "basket": record(basket),
                               "distractor": record(distractor)},
                      params={"side": side, "table_height": height, "distractor_kind": kind})

    def instruction(self, layout: Layout) -> str:
        return "Pick up the apple from the table and put it into the fruit basket."

    def check(self, world, layout: Layout) -> list[bool]:
        inside = layout.records["basket"]["regions"]["inside"]
        apple = world.body_pos("apple")
        return [
            held_by_any(world, "apple"),
            above_opening(world, apple, inside),
            resting_in(world, "apple", inside),
        ]
