"""pick_clothes_from_washing_machine: open the washer, take the yellow cloth out, put it into the
box on the right, close the washer.

Layout: a front-loading washer ahead of the robot with its door closed (hinged on its left edge,
seen from the front), the yellow cloth on the drum's floor near the opening, a box on a stand to
the washer's right, a detergent bottle on the washer's top (the distractor), and the robot's
start pose.

SIMPLIFICATION (stated): the drum's floor is a static block raised to ~0.42 m, within the reach
of the crouching G1 (a real front-loader's drum bottom sits lower).
"""

from __future__ import annotations

import numpy as np

from omega0.sim import scene
from omega0.sim.scene import Region
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.common import REST_SPEED, body_speed, held_by_any, record, region_from, rest_height

STAGES = [
    "Open the washing-machine door",
    "Completely take out the yellow cloth from the washing machine",
    "Place the yellow cloth completely into the right box",
    "Fully close the washing-machine door",
]
WASHER_SIZE = (0.55, 0.6, 0.85)
DRUM_FLOOR = 0.42  # m: top of the raised drum floor
STAND_H = 0.55
OPEN = 1.2  # rad: the door counts as open beyond this
CLOSED = 0.04  # rad: fully closed below this


def corners(world, body: str, half) -> np.ndarray:
    """The 8 corners (world frame) of a box body with half extents ``half``."""
    c, rot = world.body_pos(body), world.body_mat(body)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    return c + (signs * np.asarray(half, dtype=np.float64)) @ rot.T


class PickClothesFromWashingMachine(Task):
    name = "pick_clothes_from_washing_machine"
    stages = STAGES
    time_limit_s = 90.0

    def build(self, spec, rng: np.random.Generator) -> Layout:
        wx, wy = float(1.0 + rng.uniform(-0.05, 0.05)), float(rng.uniform(-0.05, 0.10))
        washer = scene.add_appliance(spec, "washer", "washer", pos=(wx, wy), yaw=0.0, size=WASHER_SIZE,
                                     door_range=(0.0, 1.75))
        dx, dy, dz = (s / 2 for s in WASHER_SIZE)
        t = 0.02
        scene.add_block(spec, "drum_floor", (wx, wy, 0.1), (dx - t, dy - t, (DRUM_FLOOR - 0.1) / 2),
                        rgba=(0.7, 0.72, 0.75, 1.0))
        # The whole washer (door included): no corner of a cloth taken out may lie in it.
        volume = Region("washer_volume", (-0.015, 0.0, dz), (dx + 0.015, dy, dz), body="washer_box")
        drum = Region("washer_drum", (0.0, 0.0, (DRUM_FLOOR + WASHER_SIZE[2] - t) / 2),
                      (dx - t, dy - t, (WASHER_SIZE[2] - t - DRUM_FLOOR) / 2), body="washer_box")
        cx = wx - dx + float(rng.uniform(0.12, 0.17))
        cy = wy + float(rng.uniform(-0.16, -0.06))  # right of centre: the crouching robot keeps clear of the door
        cloth = scene.add_item(spec, "cloth", "cloth", (cx, cy, DRUM_FLOOR + rest_height("cloth")),
                               yaw=float(rng.uniform(-0.3, 0.3)))
        bottle = scene.add_item(spec, "detergent", "bottle", (wx + float(rng.uniform(0.0, 0.12)),
                                                              wy + float(rng.uniform(-0.15, 0.15)),
                                                              WASHER_SIZE[2] + rest_height("bottle")),
                                rgba=(0.2, 0.4, 0.9, 1.0))
        bx, by = wx - dx - float(rng.uniform(0.0, 0.1)), wy - dy - float(rng.uniform(0.45, 0.55))
        stand = scene.add_table(spec, "stand", (bx, by), size=(0.42, 0.42), height=STAND_H, rgba=(0.5, 0.5, 0.55, 1.0))
        box = scene.add_basket(spec, "box", (bx, by), size=(0.38, 0.34), height=0.10, base_z=STAND_H)
        start = (float(wx - dx - rng.uniform(0.9, 1.2)), float(wy - 0.25 + rng.uniform(-0.15, 0.15)),
                 float(rng.uniform(-0.3, 0.3)))
        return Layout(self.name, start,
                      records={"washer": record(washer), "drum": record(drum), "volume": record(volume),
                               "cloth": record(cloth), "box": record(box), "stand": record(stand),
                               "distractor": record(bottle)},
                      params={"washer_xy": [wx, wy], "stand_height": STAND_H, "drum_floor": DRUM_FLOOR})

    def instruction(self, layout: Layout) -> str:
        return ("Open the washing machine, take the yellow cloth out, put it into the box on the right, "
                "then close the washing machine.")

    def check(self, world, layout: Layout) -> list[bool]:
        angle = world.joint_pos(layout.records["washer"]["joint"])
        pts = corners(world, "cloth", layout.records["cloth"]["size"])
        volume = region_from(layout.records["volume"])
        inside = region_from(layout.records["box"]["regions"]["inside"])
        out = not any(world.in_region(volume, p) for p in pts)
        placed = (all(world.in_region(inside, p) for p in pts) and not held_by_any(world, "cloth")
                  and body_speed(world, "cloth") < REST_SPEED)
        return [angle > OPEN, out, placed, angle < CLOSED]
