"""Expert for pick_and_place: walk to the apple, top grasp, side-step to the basket, drop."""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert

APPLE_R = 0.04


class PickAndPlaceExpert(ScriptedExpert):
    task_name = "pick_and_place"

    def script(self):
        side = self.layout.params["side"]
        w = self.world
        yield from self.stand_up()
        apple = w.body_pos("apple")
        yield from self.walk_to(self.jittered(self.stance_for(apple, side, 0.0)))
        yield from self.grasp_top(side, "apple", lambda: self.world.body_pos("apple") + np.array([0, 0, APPLE_R]))
        basket = self.world.body_pos("basket")
        yield from self.walk_to(self.stance_for(basket, side, 0.0), carry=(side,))
        rim = basket[2] + 0.10
        target = np.array([basket[0], basket[1], rim + APPLE_R + 0.05])
        yield from self.release_over(side, target, body="apple")
        yield from self.relax()
        yield from self.planner.stand(10)
