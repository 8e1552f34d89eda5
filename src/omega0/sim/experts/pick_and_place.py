"""Expert for pick_and_place: walk to the apple, top grasp, side-step to the basket, drop.

Taking over mid-episode (``takeover=True``, DAgger), the script re-plans from the world state:
the apple already in the basket -> relax; already held (by either hand) -> straight to the
transport with that hand; otherwise the walk to the grasp stance from wherever the robot is.
"""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert
from omega0.sim.tasks.common import region_from

APPLE_R = 0.04


class PickAndPlaceExpert(ScriptedExpert):
    task_name = "pick_and_place"
    supports_takeover = True

    def script(self):
        side = self.layout.params["side"]
        w = self.world
        held = None
        if self.takeover:
            held = next((s for s in (side, "left", "right") if self.held(s) == "apple"), None)
            yield from self.take_over(keep=(held,) if held else ())
            if held is None and self._apple_in_basket():
                yield from self.relax()
                yield from self.planner.stand(10)
                return
            side = held or side
        else:
            yield from self.stand_up()
        if held is None:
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

    def _apple_in_basket(self) -> bool:
        """The apple lies in the basket (inside its region, released)."""
        inside = self.layout.records["basket"]["regions"]["inside"]

        return bool(self.world.in_region(region_from(inside), self.world.body_pos("apple")))
