"""Door skills shared by the appliance experts (fridge, washer): open by walking an arc while
holding the handle, let go, push closed along the same arc.

The appliances' doors hinge about -z on the box's left front edge (seen from the front), so
for hinge angle theta the door frame is the hinge point with yaw -theta. Opening: the left
hand welds to the handle and the base keeps a fixed pose in the door frame while the door
swings (the robot walks around the hinge with it). Closing: a push on the outer face near the
free edge along the same arc in reverse — a push, not a grasp, since the Dex3 thumb hangs
below the palm and would shove the open door before a weld could form.
"""

from __future__ import annotations

import numpy as np

from omega0.sim.motion.planner import se2_compose, se2_inverse

PUSH_TO = -0.06  # rad: push a little past closed (the box stops the door)


def door_rot(theta: float) -> np.ndarray:
    """The door's rotation for hinge angle theta (the hinge axis is -z)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


class DoorSkills:
    """Mixin for a :class:`~omega0.sim.experts.base.ScriptedExpert` with one hinged door.

    Call :meth:`bind_door` with the appliance record first.
    """

    def bind_door(self, rec: dict) -> None:
        self.rec = rec
        hinge_joint = self.world.model.joint(rec["joint"])
        self.hinge = self.world.body_pos(self.world.model.body(int(hinge_joint.bodyid[0])).name)
        self.hinge[2] = 0.0
        self.b_local = None

    def door_angle(self) -> float:
        return self.world.joint_pos(self.rec["joint"])

    def door_frame(self, theta: float) -> np.ndarray:
        return np.array([self.hinge[0], self.hinge[1], -theta])

    def door_point(self, theta: float, local) -> np.ndarray:
        """A point given in the door frame (relative to the hinge, at theta = 0) in the world."""
        return self.hinge + door_rot(theta) @ np.asarray(local, dtype=np.float64)

    def grasp_handle(self, side: str):
        handle = self.world.geom_pos(self.rec["handle_geom"])
        out = door_rot(self.door_angle()) @ np.array([-1.0, 0.0, 0.0])  # the door's outward normal
        h, pitch = self.height_for(handle[2])
        yield from self.planner.move(palms={side: handle + 0.10 * out}, normals={side: -out}, hand={side: 0.0},
                                     height=h, torso_pitch=pitch)
        yield from self.planner.move(palms={side: handle + 0.032 * out})
        yield from self.servo(side, handle + 0.032 * out)
        yield from self.planner.set_hand(side, 1.0, frames=4)
        yield from self.wait_until(lambda: self.held(side) == self.rec["body"], 30, "the hand holds the door")

    def swing_open(self, side: str, theta1: float, frames: int = 150):
        """Move the held door to theta1, the base keeping its pose in the door frame."""
        theta0 = self.door_angle()
        rel = door_rot(theta0).T @ (self.world.palm_pos(side) - self.hinge)  # the palm at theta = 0
        self.b_local = se2_compose(se2_inverse(self.door_frame(theta0)), np.asarray(self.world.base_pose()[:3]))

        def th(a):
            return theta0 + a * (theta1 - theta0)

        yield from self.planner.move_along(
            frames, {side: lambda a: self.hinge + door_rot(th(a)) @ rel},
            base_path=lambda a: se2_compose(self.door_frame(th(a)), self.b_local))

    def let_go(self, side: str, back):
        yield from self.planner.set_hand(side, 0.0, frames=4)
        yield from self.wait_until(lambda: self.held(side) is None, 20, "the hand let go of the door")
        yield from self.planner.move(palms={side: self.planner.palm_world(side) + back})
        yield from self.relax((side,))

    def push_closed(self, side: str, push_local, frames: int = 150):
        """Walk back to the arc at the door's angle, then push its outer face at push_local (door
        frame, just outside the face) along the arc until closed."""
        theta = self.door_angle()
        yield from self.walk_to(se2_compose(self.door_frame(theta), self.b_local))
        p_local = np.asarray(push_local, dtype=np.float64)
        pre = self.door_point(theta, p_local + np.array([-0.06, 0.0, 0.0]))
        h, pitch = self.height_for(p_local[2])
        yield from self.planner.move(palms={side: pre}, normals={side: door_rot(theta) @ np.array([1.0, 0.0, 0.0])},
                                     hand={side: 0.0}, height=h, torso_pitch=pitch)

        def th(a):
            return theta + a * (PUSH_TO - theta)

        self.planner.normals[side] = None  # free the wrist while the hand sweeps the arc
        yield from self.planner.move_along(
            frames, {side: lambda a: self.hinge + door_rot(th(a)) @ p_local},
            base_path=lambda a: se2_compose(self.door_frame(th(a)), self.b_local))
        yield from self.planner.stand(10)
        yield from self.planner.move(palms={side: self.planner.palm_world(side) + np.array([-0.12, 0.0, 0.0])})

    def open_and_go_around(self, width: float, front_y: float, open_to: float):
        """Left hand on the handle, walk the arc while the door swings to ``open_to``, let go on the
        door's outer side, walk around its free end to the box's front (heading -y, then +x at
        ``front_y``). Returns (theta, the free end's world point)."""
        handle = self.world.geom_pos(self.rec["handle_geom"])
        yield from self.walk_to(self.stance_for(handle, "left", 0.0, forward=0.32, lateral=0.16))
        yield from self.grasp_handle("left")
        yield from self.swing_open("left", open_to)
        theta = self.door_angle()
        # Straight out along the door's normal before relaxing: the Dex3 thumb points at the door.
        yield from self.let_go("left", door_rot(theta) @ np.array([-0.22, 0.0, 0.0]))
        end = self.door_point(theta, [0.0, -width, 0.0])
        for p in self.around_door_end(theta, width, front_y, -np.pi / 2):
            yield from self.walk_to(p)
        return theta, end

    def around_door_end(self, theta: float, width: float, front_y: float, heading: float):
        """Waypoints around the open door's free end (outer side -> front of the box)."""
        end = self.door_point(theta, [0.0, -width, 0.0])
        return [np.array([end[0] - 0.45, end[1] + 0.25, heading]), np.array([end[0] - 0.45, front_y, 0.0])]
