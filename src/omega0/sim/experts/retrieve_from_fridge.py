"""Expert for retrieve_from_fridge.

Door: the left hand takes the handle and the robot walks an arc around the hinge holding a
fixed pose in the door's frame (so the handle stays at its front-left) while the door
swings open; it lets go on the door's outer side, walks around the door's free end, takes
one fruit in each hand, backs out, walks around the door to the basket, drops both, and
closes the door by pushing its outer face near the free edge along the same arc in reverse
(see :mod:`omega0.sim.experts.doors`).
"""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert
from omega0.sim.experts.doors import DoorSkills
from omega0.sim.tasks.common import rest_height
from omega0.sim.tasks.retrieve_from_fridge import FRIDGE_SIZE

OPEN_TO = 1.70  # rad (the door range ends at 1.75): wide open, clear of the arms


class RetrieveFromFridgeExpert(DoorSkills, ScriptedExpert):
    task_name = "retrieve_from_fridge"

    def script(self):
        self.bind_door(self.layout.records["fridge"])
        fy = self.layout.params["fridge_xy"][1]
        yield from self.stand_up()
        # 1. Open: left hand on the handle, walk the arc; 2. around the door's free end to the fridge front.
        _, end = yield from self.open_and_go_around(FRIDGE_SIZE[1], fy - 0.05, OPEN_TO)
        fruits = [f["body"] for f in self.layout.records["fruits"]]  # fruit0 on the left, fruit1 on the right
        mid = 0.5 * (self.world.body_pos(fruits[0]) + self.world.body_pos(fruits[1]))
        # away from the door: the arms stay clear of it
        yield from self.walk_to(np.array([mid[0] - 0.33, mid[1] - 0.07, 0.0]))
        kinds = self.layout.params["kinds"]
        for side, fruit, kind in (("left", fruits[0], kinds[0]), ("right", fruits[1], kinds[1])):
            top = np.array([0.0, 0.0, rest_height(kind)])
            yield from self.grasp_top(side, fruit, lambda f=fruit, t=top: self.world.body_pos(f) + t, back=0.10,
                                      lift=0.06)
        # Back both hands out of the fridge before walking.
        pulls = {s: self.planner.palm_world(s) + np.array([-0.16, 0.0, 0.02]) for s in ("left", "right")}
        yield from self.planner.move(palms=pulls)
        # 3. Around the door again to the basket on the left.
        basket = self.world.body_pos("basket")
        stance = np.array([basket[0], basket[1] - 0.33, np.pi / 2])
        yield from self.walk_to(np.array([end[0] - 0.45, fy - 0.05, np.pi / 2]), carry=("left", "right"), back=0.15)
        yield from self.walk_to(np.array([end[0] - 0.50, end[1] + 0.30, np.pi / 2]), carry=("left", "right"))
        yield from self.walk_to(stance, carry=("left", "right"))
        rim = basket[2] + 0.10
        for side, fruit, lat, kind in (("left", fruits[0], 0.07, kinds[0]), ("right", fruits[1], -0.07, kinds[1])):
            # heading +y: the robot's left is -x
            target = np.array([basket[0] - lat, basket[1], rim + rest_height(kind) + 0.05])
            yield from self.release_over(side, target, body=fruit, lift_after=0.06)
        yield from self.relax()
        # 4. Close: back to the arc's open end (on the door's outer side), then push the outer face
        #    near the free edge along the arc, walking it in reverse.
        yield from self.push_closed("left", [-0.05, -0.46, 1.0])
        yield from self.relax()
        yield from self.planner.stand(10)
