"""Expert for put_clothes_into_bucket: squat to the cloth on the bed, top grasp, step back,
turn right to the right basket, drop the cloth into it."""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert
from omega0.sim.tasks.common import rest_height


class PutClothesIntoBucketExpert(ScriptedExpert):
    task_name = "put_clothes_into_bucket"

    def script(self):
        side = "right"
        yield from self.stand_up()
        cloth = self.world.body_pos("cloth")
        yield from self.walk_to(self.stance_for(cloth, side, 0.0))
        top = np.array([0.0, 0.0, rest_height("cloth")])
        # Thin cloth: the palm site stops over the cloth's rear part so the thumb, which hangs
        # below and behind the palm, comes down behind the cloth instead of dragging it.
        yield from self.grasp_top(side, "cloth", lambda: self.world.body_pos("cloth") + top, clearance=0.03,
                                  lift=0.15, ahead=-0.055)
        up = self.planner.palm_world(side)
        up[2] = max(up[2], 0.85)
        yield from self.planner.move(palms={side: up}, height=self.stand_height, torso_pitch=0.0)
        basket = self.world.body_pos("basket_right")
        yaw = -np.pi / 2  # the right basket: turn right to face it
        yield from self.walk_to(self.stance_for(basket, side, yaw), carry=(side,), back=0.3)
        rim = basket[2] + 0.18
        yield from self.release_over(side, np.array([basket[0], basket[1], rim + 0.06]), body="cloth")
        yield from self.relax()
        yield from self.planner.stand(10)
