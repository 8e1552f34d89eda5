"""Expert for retrieve_from_fridge.

Door: the left hand takes the handle and the robot walks an arc around the hinge holding a
fixed pose in the door's frame (so the handle stays at its front-left) while the door
swings open; it lets go on the door's outer side, walks around the door's free end, takes
one fruit in each hand, backs out, walks around the door to the basket, drops both, and
closes the door by pushing its outer face near the free edge along the same arc in reverse
(a push, not a grasp: the Dex3 thumb, which hangs below the palm, would shove the door
before a weld could form).
"""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert
from omega0.sim.motion.planner import se2_compose, se2_inverse
from omega0.sim.tasks.common import rest_height
from omega0.sim.tasks.retrieve_from_fridge import FRIDGE_SIZE

PUSH_TO = -0.06  # rad: push a little past closed (the box stops the door)
OPEN_TO = 1.70  # rad (the door range ends at 1.75): wide open, clear of the arms


def _rot(theta: float) -> np.ndarray:
    """The door's rotation for hinge angle theta (the hinge axis is -z)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


class RetrieveFromFridgeExpert(ScriptedExpert):
    task_name = "retrieve_from_fridge"

    def _door_frame(self, theta: float) -> np.ndarray:
        return np.array([self.hinge[0], self.hinge[1], -theta])

    def _swing(self, side: str, theta0: float, theta1: float, frames: int):
        """Move the held door from theta0 to theta1, the base keeping its pose in the door frame."""
        palm = self.world.palm_pos(side)
        rel = _rot(theta0).T @ (palm - self.hinge)  # the palm in the door frame at theta = 0
        b_local = se2_compose(se2_inverse(self._door_frame(theta0)), np.asarray(self.world.base_pose()[:3]))

        def th(a):
            return theta0 + a * (theta1 - theta0)

        yield from self.planner.move_along(
            frames, {side: lambda a: self.hinge + _rot(th(a)) @ rel},
            base_path=lambda a: se2_compose(self._door_frame(th(a)), b_local))

    def _grasp_handle(self, side: str):
        handle = self.world.geom_pos(self.rec["handle_geom"])
        theta = self.world.joint_pos(self.rec["joint"])
        out = _rot(theta) @ np.array([-1.0, 0.0, 0.0])  # the door's outward normal
        yield from self.planner.move(palms={side: handle + 0.10 * out}, normals={side: -out}, hand={side: 0.0})
        yield from self.planner.move(palms={side: handle + 0.032 * out})
        yield from self.servo(side, handle + 0.032 * out)
        yield from self.planner.set_hand(side, 1.0, frames=4)
        yield from self.wait_until(lambda: self.held(side) == self.rec["body"], 30, "the hand holds the door")

    def _let_go(self, side: str, back):
        yield from self.planner.set_hand(side, 0.0, frames=4)
        yield from self.wait_until(lambda: self.held(side) is None, 20, "the hand let go of the door")
        yield from self.planner.move(palms={side: self.planner.palm_world(side) + back})
        yield from self.relax((side,))

    def script(self):
        w = self.world
        self.rec = self.layout.records["fridge"]
        hinge_joint = w.model.joint(self.rec["joint"])
        body = w.model.body(int(hinge_joint.bodyid[0]))
        self.hinge = w.body_pos(body.name)
        self.hinge[2] = 0.0
        fy = self.layout.params["fridge_xy"][1]
        yield from self.stand_up()
        # 1. Open: left hand on the handle, walk the arc.
        handle = w.geom_pos(self.rec["handle_geom"])
        yield from self.walk_to(self.stance_for(handle, "left", 0.0, forward=0.32, lateral=0.16))
        yield from self._grasp_handle("left")
        self.b_local = se2_compose(se2_inverse(self._door_frame(self.world.joint_pos(self.rec["joint"]))),
                                   np.asarray(self.world.base_pose()[:3]))  # the arc's base pose in the door frame
        yield from self._swing("left", self.world.joint_pos(self.rec["joint"]), OPEN_TO, 150)
        theta = self.world.joint_pos(self.rec["joint"])
        yield from self._let_go("left", _rot(theta) @ np.array([-0.10, 0.0, 0.0]))
        # 2. Around the door's free end to the fridge front.
        end = self.hinge + _rot(theta) @ np.array([0.0, -FRIDGE_SIZE[1], 0.0])
        around = [np.array([end[0] - 0.45, end[1] + 0.25, -np.pi / 2]), np.array([end[0] - 0.45, fy - 0.05, 0.0])]
        for p in around:
            yield from self.walk_to(p)
        fruits = [f["body"] for f in self.layout.records["fruits"]]  # fruit0 on the left, fruit1 on the right
        mid = 0.5 * (self.world.body_pos(fruits[0]) + self.world.body_pos(fruits[1]))
        yield from self.walk_to(np.array([mid[0] - 0.33, mid[1] - 0.07, 0.0]))  # away from the door: the arms stay clear of it
        kinds = self.layout.params["kinds"]
        for side, fruit, kind in (("left", fruits[0], kinds[0]), ("right", fruits[1], kinds[1])):
            top = np.array([0.0, 0.0, rest_height(kind)])
            yield from self.grasp_top(side, fruit, lambda f=fruit, t=top: self.world.body_pos(f) + t, back=0.10, lift=0.06)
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
        yield from self._push_closed("left")
        yield from self.relax()
        yield from self.planner.stand(10)

    def _push_closed(self, side: str):
        theta = self.world.joint_pos(self.rec["joint"])
        yield from self.walk_to(se2_compose(self._door_frame(theta), self.b_local))
        p_local = np.array([-0.05, -0.46, 1.0])  # 3.5 cm outside the outer face, near the free edge
        toward = np.array([1.0, 0.0, 0.0])  # the door's inward normal, door frame
        pre = self.hinge + _rot(theta) @ (p_local + np.array([-0.06, 0.0, 0.0]))
        yield from self.planner.move(palms={side: pre}, normals={side: _rot(theta) @ toward}, hand={side: 0.0})

        def th(a):
            return theta + a * (PUSH_TO - theta)

        self.planner.normals[side] = None  # free the wrist while the hand sweeps the arc
        yield from self.planner.move_along(
            150, {side: lambda a: self.hinge + _rot(th(a)) @ p_local},
            base_path=lambda a: se2_compose(self._door_frame(th(a)), self.b_local))
        yield from self.planner.stand(10)
        yield from self.planner.move(palms={side: self.planner.palm_world(side) + np.array([-0.12, 0.0, 0.0])})
