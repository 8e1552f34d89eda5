"""Expert for washing_machine: top-grasp the towel in the basket, step back and over to the
washer carrying it close to the body, squat before the opening, pass the towel through it
level while stepping in, drop it inside, pull the hand back out the same way."""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert
from omega0.sim.motion.planner import se2_compose
from omega0.sim.tasks.common import region_from, rest_height


class WashingMachineExpert(ScriptedExpert):
    task_name = "washing_machine"

    def script(self):
        side = "right"
        yield from self.stand_up()
        towel = self.world.body_pos("towel")
        yield from self.walk_to(self.stance_for(towel, side, 0.0))
        top = np.array([0.0, 0.0, rest_height("towel")])
        # Flat towel: the palm site stops over its rear part so the hanging thumb lands behind it.
        yield from self.grasp_top(side, "towel", lambda: self.world.body_pos("towel") + top, clearance=0.03,
                                  lift=0.15, ahead=-0.09)
        drum = region_from(self.layout.records["drum"])
        c, rot = self.world.region_pose(drum)
        front = c + rot @ np.array([-drum.half_size[0], 0.0, 0.0])
        inside = front + rot @ np.array([0.16, 0.0, 0.0])
        inside[2] = 0.50
        before = front + rot @ np.array([-0.10, 0.0, 0.0])
        before[2] = 0.52
        face = float(np.arctan2(rot[1, 0], rot[0, 0]))
        # Carry the towel close to the body, clear of the washer, and stop with it before the opening.
        pose = self.planner.corrected_pose()
        near = np.array([*se2_compose(pose, np.array([0.22, -0.18, 0.0]))[:2], 0.80])
        yield from self.planner.move(palms={side: near})
        stance = self.stance_for(before, side, face, forward=0.26)
        yield from self.walk_to(stance, carry=(side,), back=0.3)
        h, pitch = self.height_for(before[2])
        yield from self.planner.move(palms={side: before}, height=h, torso_pitch=pitch)
        # Pass the towel through the opening while stepping in, then let go inside.
        yield from self.planner.move(palms={side: inside}, base_goal=se2_compose(stance, np.array([0.12, 0.0, 0.0])))
        yield from self.release_over(side, inside, body="towel", lift_after=0.0)
        out = self.planner.palm_world(side) + rot @ np.array([-0.25, 0.0, 0.0])
        yield from self.planner.move(palms={side: out}, base_goal=stance)
        yield from self.relax()
        yield from self.planner.stand(10)
