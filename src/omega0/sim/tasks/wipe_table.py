"""wipe_table: pick up the cloth and wipe the blue marks off the table.

Layout: a table ahead of the robot, a cloth near its front edge on one side (so either
hand), two or three blue marks spread along the front of the table, a distractor cup at the
back, and the robot's start pose. A mark is cleaned by the World when a wiper (the cloth)
slides over it close to the surface (``World.stain``: 1 dirty .. 0 clean).
"""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import held_by_any, local_to_world, record

STAGES = [
    "Correctly grasp the cloth",
    "Make effective wiping contact with the blue-marked region",
    "Remove all specified blue marks",
]
BLUE = (0.15, 0.3, 0.95, 0.9)
CLEAN = 0.05  # stain level at or below which a mark counts as removed


class WipeTable(Task):
    name = "wipe_table"
    stages = STAGES
    time_limit_s = 60.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        table_xy = (0.85 + rng.uniform(-0.05, 0.05), rng.uniform(-0.10, 0.10))
        height = float(rng.uniform(0.72, 0.78))
        depth = 0.6
        table = scene.add_table(spec, "table", table_xy, size=(depth, 1.2), height=height)
        side = "right" if rng.random() < 0.5 else "left"
        sgn = -1.0 if side == "right" else 1.0
        cloth_xy = local_to_world(table_xy, 0.0, (-depth / 2 + rng.uniform(0.14, 0.20), sgn * rng.uniform(0.28, 0.38)))
        cloth = scene.add_item(spec, "cloth", "cloth", (cloth_xy[0], cloth_xy[1], height + 0.009),
                               yaw=rng.uniform(-0.4, 0.4))
        n = int(rng.integers(2, 4))
        ys = np.sort(rng.uniform(-0.18, 0.18, size=n))
        ys = ys + np.linspace(-0.12, 0.12, n) * (n > 1)  # spread so marks do not overlap
        stains = []
        for i, y in enumerate(ys):
            sx = -depth / 2 + rng.uniform(0.14, 0.24)
            p = local_to_world(table_xy, 0.0, (sx, float(y)))
            stains.append(scene.add_stain(spec, f"mark{i}", (p[0], p[1], height),
                                          radius=float(rng.uniform(0.035, 0.05)), rgba=BLUE))
        cup_xy = local_to_world(table_xy, 0.0, (rng.uniform(0.1, 0.2), rng.uniform(-0.4, 0.4)))
        distractor = scene.add_item(spec, "distractor", "cup", (cup_xy[0], cup_xy[1], height + 0.051))
        start = (float(table_xy[0] - depth / 2 - rng.uniform(0.40, 0.80)), float(rng.uniform(-0.20, 0.20)),
                 float(rng.uniform(-0.30, 0.30)))
        return Layout(self.name, start,
                      records={"table": record(table), "cloth": record(cloth), "stains": [record(s) for s in stains],
                               "distractor": record(distractor)},
                      params={"side": side, "table_height": height, "num_marks": n})

    def instruction(self, layout: Layout) -> str:
        n = layout.params["num_marks"]
        return f"Pick up the cloth and wipe the {n} blue marks off the table."

    def check(self, world, layout: Layout) -> list[bool]:
        levels = [world.stain(s["name"]) for s in layout.records["stains"]]
        held = held_by_any(world, "cloth")
        return [held, held and min(levels) < 1.0, all(lv <= CLEAN for lv in levels)]
