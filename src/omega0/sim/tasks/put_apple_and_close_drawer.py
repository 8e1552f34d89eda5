"""put_apple_and_close_drawer: put the apple into the open drawer, then push the drawer shut.

Layout: a cabinet ahead of the robot whose drawer starts open (opening drawn), a side table
left or right of it with the apple, a distractor fruit on the cabinet top, and the robot's
start pose. The drawer is opened in ``on_reset`` (after the World is compiled).
"""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import above_opening, held_by_any, record, rest_height, resting_in

STAGES = [
    "Correctly grasp the apple",
    "Transport the apple to the target drawer region",
    "Place the apple completely inside the drawer",
    "Fully close the drawer",
]
DRAWER_SIZE = (0.45, 0.5, 0.18)
CLOSED = 0.012  # m of slide travel: below this the drawer is fully closed


class PutAppleAndCloseDrawer(Task):
    name = "put_apple_and_close_drawer"
    stages = STAGES
    time_limit_s = 60.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        cab_xy = (float(0.95 + rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.10, 0.10)))
        height = float(rng.uniform(0.78, 0.82))
        drawer = scene.add_drawer(spec, "drawer", cab_xy, size=DRAWER_SIZE, height=height, travel=0.3)
        side = "right" if rng.random() < 0.5 else "left"
        sgn = -1.0 if side == "right" else 1.0  # the table is on the hand's side
        t_h = float(rng.uniform(0.72, 0.78))
        table_xy = (cab_xy[0] - 0.05, cab_xy[1] + sgn * (DRAWER_SIZE[1] / 2 + 0.45))
        table = scene.add_table(spec, "table", table_xy, size=(0.5, 0.6), height=t_h)
        apple_xy = (table_xy[0] - 0.25 + rng.uniform(0.12, 0.18), table_xy[1] + rng.uniform(-0.12, 0.12))
        apple = scene.add_item(spec, "apple", "apple", (apple_xy[0], apple_xy[1], t_h + 0.041),
                               yaw=rng.uniform(-np.pi, np.pi))
        kind = str(rng.choice(["orange", "banana", "cup"]))
        distractor = scene.add_item(spec, "distractor", kind, (cab_xy[0] + 0.08, cab_xy[1] + rng.uniform(-0.15, 0.15),
                                                                height + rest_height(kind)))
        opening = float(rng.uniform(0.22, 0.27))
        start = (float(cab_xy[0] - DRAWER_SIZE[0] / 2 - rng.uniform(0.9, 1.2)), float(rng.uniform(-0.25, 0.25)),
                 float(rng.uniform(-0.3, 0.3)))
        return Layout(self.name, start,
                      records={"drawer": record(drawer), "table": record(table), "apple": record(apple),
                               "distractor": record(distractor)},
                      params={"side": side, "opening": opening, "cabinet_height": height, "table_height": t_h})

    def on_reset(self, world, layout: Layout) -> None:
        world.set_joint_pos(layout.records["drawer"]["joint"], layout.params["opening"])

    def instruction(self, layout: Layout) -> str:
        return "Put the apple into the open drawer, then close the drawer."

    def check(self, world, layout: Layout) -> list[bool]:
        inside = layout.records["drawer"]["inside"]
        apple = world.body_pos("apple")
        return [
            held_by_any(world, "apple"),
            held_by_any(world, "apple") and above_opening(world, apple, inside, height=0.35),
            resting_in(world, "apple", inside),
            world.joint_pos(layout.records["drawer"]["joint"]) < CLOSED,
        ]
