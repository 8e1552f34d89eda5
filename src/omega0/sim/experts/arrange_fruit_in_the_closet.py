"""Expert for arrange_fruit_in_the_closet: grasp at the table, walk and turn to the closet,
raise to the cell's height in front of it, slide in level, lower, release, back out."""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert
from omega0.sim.tasks.common import region_from

APPLE_R = 0.04


class ArrangeFruitExpert(ScriptedExpert):
    task_name = "arrange_fruit_in_the_closet"

    def script(self):
        p = self.layout.params
        side = p["side"]
        yield from self.stand_up()
        yield from self.walk_to(self.stance_for(self.world.body_pos("apple"), side, 0.0))
        yield from self.grasp_top(side, "apple", lambda: self.world.body_pos("apple") + np.array([0, 0, APPLE_R]))
        cell = region_from(self.layout.records["target"])
        c, rot = self.world.region_pose(cell)
        half = np.asarray(cell.half_size)
        face = float(np.arctan2(rot[1, 0], rot[0, 0]))  # the robot faces +x of the closet
        floor_z = c[2] - half[2]
        place = c + rot @ np.array([-half[0] + 0.12, 0.0, 0.0])
        place[2] = floor_z + APPLE_R + 0.012
        before = c + rot @ np.array([-half[0] - 0.10, 0.0, 0.0])
        before[2] = place[2] + 0.03
        yield from self.walk_to(self.stance_for(place, side, face, forward=0.32), carry=(side,))
        # Raise in front of the cell first (a via-point), then slide in level under the board above.
        yield from self.release_over(side, place, via=before, body="apple", lift_after=0.0)
        out = self.planner.palm_world(side) + rot @ np.array([-0.22, 0.0, 0.0])
        yield from self.planner.move(palms={side: out})
        yield from self.relax()
        yield from self.planner.stand(10)
