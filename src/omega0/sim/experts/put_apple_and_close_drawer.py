"""Expert for put_apple_and_close_drawer: grasp at the side table, drop into the drawer's open
part, then push the drawer front with the flat hand while stepping forward."""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert
from omega0.sim.tasks.put_apple_and_close_drawer import DRAWER_SIZE

APPLE_R = 0.04


class PutAppleAndCloseDrawerExpert(ScriptedExpert):
    task_name = "put_apple_and_close_drawer"

    def script(self):
        p = self.layout.params
        side = p["side"]
        sgn = 1.0 if side == "left" else -1.0
        rec = self.layout.records["drawer"]
        w = self.world
        yield from self.stand_up()
        yield from self.walk_to(self.stance_for(w.body_pos("apple"), side, 0.0))
        yield from self.grasp_top(side, "apple", lambda: self.world.body_pos("apple") + np.array([0, 0, APPLE_R]))
        # The open part of the drawer: between its front wall and the cabinet front.
        q = self.world.joint_pos(rec["joint"])
        drawer = self.world.body_pos(rec["body"])  # moves with the drawer
        dx, dy, dz = (s / 2 for s in DRAWER_SIZE)
        front_x = drawer[0] - dx
        place = np.array([front_x + 0.5 * q + 0.01, drawer[1] + sgn * 0.05, drawer[2] + dz + APPLE_R + 0.04])
        yield from self.walk_to(self.stance_for(place, side, 0.0), carry=(side,), back=0.25)
        yield from self.release_over(side, place, body="apple", lift_after=0.12)
        # Push the front shut with the flat hand beside the handle, stepping forward as it closes.
        y_push = drawer[1] + sgn * 0.14
        z_push = drawer[2] + 0.01
        pre = np.array([front_x - 0.07, y_push, z_push])
        stance = np.array([pre[0] - 0.24, y_push - sgn * 0.14, 0.0])
        yield from self.walk_to(stance)
        h, pitch = self.height_for(z_push)
        up = pre + np.array([-0.05, 0.0, 0.15])
        yield from self.planner.move(palms={side: pre}, via={side: up}, normals={side: np.array([1.0, 0.0, 0.0])},
                                     height=h, torso_pitch=pitch, hand={side: 0.0})
        goal = np.array([front_x + q + 0.02, y_push, z_push])  # the closed front, a little past
        yield from self.planner.move(palms={side: goal}, base_goal=stance + np.array([q - 0.02, 0.0, 0.0]),
                                     frames=int(30 * (q + 0.1) / 0.15))
        yield from self.planner.stand(10)
        yield from self.planner.move(palms={side: self.planner.palm_world(side) + np.array([-0.12, 0.0, 0.0])})
        yield from self.relax()
        yield from self.planner.stand(10)
