"""Expert for pick_garbage: take the bin by its handle with the right hand and carry it at
the right side (clear of the stands), then for each item: side-step to it, squat/bend or
reach up to its height, top-grasp with the left hand, step back, swing the bin in front and
drop the item into it, swing the bin back to the side."""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import DOWN, ScriptedExpert
from omega0.sim.motion.planner import se2_compose
from omega0.sim.tasks.common import rest_height

SIDE_CARRY = np.array([0.0, -0.28, 0.95])  # bin palm in the heading frame while walking / reaching
FRONT_DROP = np.array([0.28, -0.08, 0.95])  # bin palm in the heading frame while dropping
# Bin-frame (x, y) drop point of each item: along the left side of the handle bar (which runs
# along x), 10 cm apart, all within the left hand's reach.
DROP_SPOTS = ((0.10, 0.07), (-0.10, 0.07), (0.0, 0.07))


class PickGarbageExpert(ScriptedExpert):
    task_name = "pick_garbage"

    def _bin_to(self, heading_point):
        pose = self.planner.corrected_pose()
        p = se2_compose(pose, np.array([heading_point[0], heading_point[1], 0.0]))
        yield from self.planner.move(palms={"right": np.array([p[0], p[1], heading_point[2]])},
                                     normals={"right": DOWN})

    def script(self):
        w = self.world
        rec = self.layout.records["bin"]
        yield from self.stand_up()
        handle = w.geom_pos(rec["handle_geom"])
        yield from self.walk_to(self.stance_for(handle, "right", 0.0))
        yield from self.grasp_top("right", "bin",
                                  lambda: self.world.geom_pos(rec["handle_geom"]) + np.array([0, 0, 0.008]), lift=0.12)
        yield from self._bin_to(SIDE_CARRY)
        for item, spot in zip(self.layout.records["garbage"], DROP_SPOTS, strict=True):
            body, kind = item["body"], item["kind"]
            self.planner.carry("right")
            yield from self.walk_to(self.stance_for(self.world.body_pos(body), "left", 0.0), carry=("right",))
            top = np.array([0.0, 0.0, rest_height(kind) - 0.001])
            yield from self.grasp_top("left", body, lambda b=body, t=top: self.world.body_pos(b) + t, lift=0.10)
            up = self.planner.palm_world("left")
            up[2] = max(up[2], 0.95)  # lift to carrying height while standing up straight again
            yield from self.planner.move(palms={"left": up}, height=self.stand_height, torso_pitch=0.0)
            yield from self.walk_to(se2_compose(self.planner.corrected_pose(), np.array([-0.30, 0.0, 0.0])),
                                    carry=("left", "right"))
            yield from self._bin_to(FRONT_DROP)
            yield from self.planner.stand(12)  # > W frames: the world has caught up with the bin's move
            def target(spot=spot, kind=kind):
                # Each item to its own part of the bin, beside the handle bar (which runs along x),
                # from the bin's pose when read (the carried bin sways as the arms move).
                c, rot = self.world.body_pos("bin"), self.world.body_mat("bin")
                p = c + rot @ np.array([spot[0], spot[1], 0.0])
                p[2] = c[2] + rec["height"] + rest_height(kind) + 0.05
                return p

            yield from self.release_over("left", target, body=body, lift_after=0.08)
            yield from self.relax(("left",))
            yield from self._bin_to(SIDE_CARRY)
        yield from self.planner.stand(15)
