"""washing_machine: take the towel from the basket and put it into the washing machine.

Layout: a front-loading washer ahead of the robot with its door open (opened in
``on_reset``), a basket on a stand to its right holding the towel (the target) and a
distractor cloth, and the robot's start pose.
"""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.scene import Region
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import held_by_any, record, region_from, rest_height, resting_in

STAGES = [
    "Correctly pick up the towel from the basket",
    "Transport the towel to the washing-machine opening",
    "Place the towel completely inside the washing machine",
]
WASHER_SIZE = (0.55, 0.6, 0.85)
DOOR_OPEN = 1.65
STAND_H = 0.55


class WashingMachine(Task):
    name = "washing_machine"
    stages = STAGES
    time_limit_s = 60.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        wx, wy = float(1.0 + rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.05, 0.15))
        washer = scene.add_appliance(spec, "washer", "washer", pos=(wx, wy), yaw=0.0, size=WASHER_SIZE,
                                     door_range=(0.0, 1.75))
        dx, dy, dz = (s / 2 for s in WASHER_SIZE)
        # The whole drum above the bottom board (the primitive's region starts 5 cm above it).
        drum = Region("washer_drum", (0.0, 0.0, (0.1 + WASHER_SIZE[2] - 0.02) / 2),
                      (dx - 0.04, dy - 0.04, (WASHER_SIZE[2] - 0.12) / 2 + 0.005), body="washer_box")
        bx, by = wx - dx - float(rng.uniform(0.0, 0.1)), wy - dy - float(rng.uniform(0.45, 0.55))
        scene.add_table(spec, "stand", (bx, by), size=(0.42, 0.42), height=STAND_H, rgba=(0.5, 0.5, 0.55, 1.0))
        basket = scene.add_basket(spec, "basket", (bx, by), size=(0.38, 0.34), height=0.10, base_z=STAND_H)
        towel = scene.add_item(spec, "towel", "towel",
                               (bx + float(rng.uniform(-0.02, 0.02)), by + float(rng.uniform(-0.02, 0.02)),
                                                         STAND_H + 0.01 + rest_height("towel")),
                               yaw=float(rng.uniform(-0.25, 0.25)))
        cloth = scene.add_item(spec, "cloth", "cloth", (bx - 0.6, by + float(rng.uniform(-0.1, 0.1)), 0.009))
        start = (float(wx - dx - rng.uniform(0.9, 1.2)), float(rng.uniform(-0.35, -0.05)),
                 float(rng.uniform(-0.3, 0.3)))
        return Layout(self.name, start,
                      records={"washer": record(washer), "drum": record(drum), "basket": record(basket),
                               "towel": record(towel), "cloth": record(cloth)},
                      params={"washer_xy": [wx, wy], "door_open": DOOR_OPEN})

    def on_reset(self, world, layout: Layout) -> None:
        world.set_joint_pos(layout.records["washer"]["joint"], layout.params["door_open"])

    def instruction(self, layout: Layout) -> str:
        return "Take the towel out of the basket and put it into the washing machine."

    def check(self, world, layout: Layout) -> list[bool]:
        drum = region_from(layout.records["drum"])
        c, rot = world.region_pose(drum)
        opening = c + rot @ np.array([-drum.half_size[0], 0.0, 0.0])
        towel = world.body_pos("towel")
        held = held_by_any(world, "towel")
        return [held, held and float(np.linalg.norm(towel - opening)) < 0.25, resting_in(world, "towel", drum)]
