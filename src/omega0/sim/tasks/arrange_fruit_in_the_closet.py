"""arrange_fruit_in_the_closet: walk the apple from the table to the closet cell the
instruction names (row and column), and place it there.

Layout: a table ahead of the robot with the apple near its front edge (either side, so
either hand), a 3x2 closet 1.3-1.7 m to the robot's left or right facing the table area
(so the robot must walk and turn), the target cell drawn at random, a distractor fruit
already in another cell, and the robot's start pose.
"""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import held_by_any, local_to_world, record, region_from, rest_height, resting_in

STAGES = [
    "Correctly grasp the apple",
    "Transport the apple near the target closet cell",
    "Align the apple with the specified closet cell",
    "Stably place the apple into the specified cell",
]
ROWS = ("bottom", "middle", "top")
COLS = ("left", "right")
CELL = (0.30, 0.26)  # width, height
DEPTH = 0.32
BASE = 0.50


class ArrangeFruitInTheCloset(Task):
    name = "arrange_fruit_in_the_closet"
    stages = STAGES
    time_limit_s = 60.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        table_xy = (0.85 + rng.uniform(-0.05, 0.05), rng.uniform(-0.10, 0.10))
        height = float(rng.uniform(0.72, 0.78))
        table = scene.add_table(spec, "table", table_xy, size=(0.6, 1.0), height=height)
        side = "right" if rng.random() < 0.5 else "left"
        sgn = -1.0 if side == "right" else 1.0
        apple_xy = local_to_world(table_xy, 0.0, (-0.3 + rng.uniform(0.12, 0.20), sgn * rng.uniform(0.05, 0.25)))
        apple = scene.add_item(spec, "apple", "apple", (apple_xy[0], apple_xy[1], height + 0.041),
                               yaw=rng.uniform(-np.pi, np.pi))
        closet_side = 1.0 if rng.random() < 0.5 else -1.0  # +1: on the robot's left
        closet_xy = (float(rng.uniform(0.2, 0.6)), float(closet_side * rng.uniform(1.3, 1.7)))
        closet_yaw = float(closet_side * np.pi / 2 + rng.uniform(-0.15, 0.15))  # front (-x local) faces the room
        closet = scene.add_shelf(spec, "closet", closet_xy, yaw=closet_yaw, rows=3, cols=2, cell=CELL, depth=DEPTH,
                                 base=BASE)
        row, col = str(rng.choice(ROWS)), str(rng.choice(COLS))
        target = f"closet_{row}_{col}"
        others = [k for k in closet.regions if k != target]
        dis_cell = str(rng.choice(others))
        dr = closet.regions[dis_cell]
        kind = str(rng.choice(["orange", "banana"]))
        dis_local = (dr.center[0] + 0.03, dr.center[1], dr.center[2] - dr.half_size[2] + rest_height(kind))
        dis_xy = local_to_world(closet_xy, closet_yaw, dis_local)
        distractor = scene.add_item(spec, "distractor", kind, tuple(dis_xy))
        start = (float(table_xy[0] - 0.3 - rng.uniform(0.40, 0.80)), float(rng.uniform(-0.20, 0.20)),
                 float(rng.uniform(-0.30, 0.30)))
        return Layout(self.name, start,
                      records={"table": record(table), "apple": record(apple), "closet": record(closet),
                               "target": record(closet.regions[target]), "distractor": record(distractor)},
                      params={"side": side, "row": row, "col": col, "target_cell": target, "closet_yaw": closet_yaw,
                              "closet_xy": list(closet_xy), "distractor_cell": dis_cell, "table_height": height})

    def instruction(self, layout: Layout) -> str:
        p = layout.params
        return f"Take the apple from the table and put it in the {p['row']} {p['col']} cell of the closet."

    def check(self, world, layout: Layout) -> list[bool]:
        cell = region_from(layout.records["target"])
        c, rot = world.region_pose(cell)
        apple = world.body_pos("apple")
        local = rot.T @ (apple - c)  # in the closet frame: -x is out of the cell's front
        half = np.asarray(cell.half_size)
        front = c + rot @ np.array([-half[0], 0.0, 0.0])
        held = held_by_any(world, "apple")
        aligned = abs(local[1]) < half[1] - 0.02 and abs(local[2]) < half[2] and -half[0] - 0.12 < local[0] < half[0]
        return [
            held,
            held and float(np.linalg.norm(apple - front)) < 0.35,
            bool(aligned),
            resting_in(world, "apple", cell),
        ]
