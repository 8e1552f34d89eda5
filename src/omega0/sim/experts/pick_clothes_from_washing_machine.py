"""Expert for pick_clothes_from_washing_machine.

Door: the left hand takes the handle and the robot walks the arc around the hinge while the
door swings open (as for the fridge, :mod:`omega0.sim.experts.doors`); it lets go on the door's
outer side and walks around the door's free end to the washer's front. Cloth: a crouching
top grasp on the drum's floor, the hand pulled straight back out of the drum, a side step to
the box on the right and a servoed drop into it. Close: back around the door's free end to the
arc's open end, then a push on the door's outer face along the arc in reverse.
"""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert
from omega0.sim.experts.doors import DoorSkills
from omega0.sim.tasks.common import rest_height
from omega0.sim.tasks.pick_clothes_from_washing_machine import WASHER_SIZE

OPEN_TO = 1.70  # rad (the door range ends at 1.75): wide open, clear of the arms
CLOTH_HALF = 0.008


class PickClothesFromWashingMachineExpert(DoorSkills, ScriptedExpert):
    task_name = "pick_clothes_from_washing_machine"

    def script(self):
        w = self.world
        self.bind_door(self.layout.records["washer"])
        wy = self.layout.params["washer_xy"][1]
        yield from self.stand_up()
        # 1. Open: left hand on the handle, walk the arc; 2. around the door's free end to the
        #    washer's front, then the cloth (right hand).
        _, end = yield from self.open_and_go_around(WASHER_SIZE[1], wy - 0.10, OPEN_TO)
        cloth = w.body_pos("cloth")
        # the left arm clear of the open door
        yield from self.walk_to(self.stance_for(cloth, "right", 0.0, lateral=0.10))
        # Thin cloth: the palm site stops over the cloth's rear part so the hanging thumb lands behind it.
        yield from self.grasp_top("right", "cloth", lambda: self.world.body_pos("cloth") + np.array([0, 0, CLOTH_HALF]),
                                  clearance=0.03, lift=0.06, ahead=-0.055)
        # Straight back out of the drum before stepping.
        yield from self.planner.move(palms={"right": self.planner.palm_world("right") + np.array([-0.28, 0.0, 0.04])})
        # Stand up with the cloth above the box's rim before stepping (a rim in the way breaks the grasp).
        up = self.planner.palm_world("right")
        up[2] = 0.80
        h, pitch = self.height_for(up[2])
        yield from self.planner.move(palms={"right": up}, height=h, torso_pitch=pitch)
        # 3. A side step to the box on the right, drop the cloth into it.
        box = w.body_pos("box")
        yield from self.walk_to(self.stance_for(box, "right", 0.0, forward=0.28), carry=("right",), back=0.1)
        target = box + np.array([0.0, 0.0, 0.10 + rest_height("cloth") + 0.05])
        yield from self.release_over("right", target, body="cloth", lift_after=0.06)
        yield from self.relax()
        # 4. Close: around the door's free end to the arc's open end (the door's outer side), then
        #    push the outer face near the free edge along the arc, walking it in reverse.
        yield from self.walk_to(np.array([end[0] - 0.45, wy - 0.10, np.pi / 2]), back=0.15)
        yield from self.walk_to(np.array([end[0] - 0.50, end[1] + 0.30, np.pi / 2]))
        yield from self.push_closed("left", [-0.05, -0.46, 0.60])
        yield from self.relax()
        yield from self.planner.stand(10)
