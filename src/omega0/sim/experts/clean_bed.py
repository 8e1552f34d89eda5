"""Expert for clean_bed: the right hand takes the brush by its T-bar, a side step left, the left
hand takes the dustpan by its T-bar (the dustpan stays on the mattress, open toward the balls);
the brush is lowered just above the mattress right of the rightmost ball and swept left along the
row, over the dustpan's thin floor, pushing the balls in (a ball left outside is swept again from
behind it); the brush rises out, the dustpan is lifted level, the robot turns left and steps to
the basket with the dustpan over it, and the left palm tilts until the balls pour out of the
dustpan's open side into the basket.
"""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import DOWN, ExpertFailure, ScriptedExpert
from omega0.sim.motion.gait import min_jerk
from omega0.sim.motion.planner import to_heading
from omega0.sim.tasks.clean_bed import BALL_RADIUS, BRUSH_HALF, PAN_HALF, PAN_WALL_T
from omega0.sim.tasks.common import region_from

PAN_INNER = PAN_HALF[0] - PAN_WALL_T  # m: half the dustpan's opening

BAR_TOP = np.array([0.0, 0.0, 0.01])  # a T-bar's top above its axis
SWEEP_CLEAR = 0.010  # m: the brush block's bottom above the mattress while sweeping
SWEEP_SPEED = 0.12  # m/s
SEGMENT = 0.12  # m: a stroke's segments between servo corrections
LATERAL_MAX = PAN_INNER - BRUSH_HALF[0] - 0.01  # m: the brush's centre off the dustpan's axis, clear of its walls
INTO_PAN = 0.085  # m: the brush's leading face ends this far past the dustpan's lip
CARRY_LIFT = 0.22  # m: the dustpan's floor above the mattress while carried
DUMP_ABOVE = 0.12  # m: the dustpan's floor above the basket's rim before tilting
TILT = np.deg2rad(60.0)  # final tilt of the dustpan (its open side down)
TILT_FRAMES = 75


class CleanBedExpert(ScriptedExpert):
    task_name = "clean_bed"

    def balls(self) -> list[str]:
        return [b["body"] for b in self.layout.records["balls"]]

    def outside(self) -> list[str]:
        pan = region_from(self.layout.records["dustpan"]["inside"])
        return [b for b in self.balls() if not self.world.in_region(pan, self.world.body_pos(b))]

    def pan_frame(self):
        """The dustpan's floor centre and its opening direction (unit, horizontal) in the world."""
        w = self.world
        rot = w.body_mat("dustpan")
        o = rot @ np.array([0.0, -1.0, 0.0])
        o[2] = 0.0
        return w.body_pos("dustpan"), o / np.linalg.norm(o)

    def brush_to(self, goal, frames=None):
        """Move the palm so that the brush's block (bottom centre, the body's origin) goes to goal."""
        offset = self.world.body_pos("brush") - self.world.palm_pos("right")  # fixed by the weld
        yield from self.planner.move(palms={"right": np.asarray(goal, dtype=np.float64) - offset}, frames=frames)

    def servo_brush(self, goal, tolerance: float = 0.004):
        yield from self.planner.stand(12)
        err = self.world.body_pos("brush") - np.asarray(goal, dtype=np.float64)
        if np.linalg.norm(err) > tolerance:
            yield from self.planner.move(palms={"right": self.planner.palms["right"] - err}, frames=8)

    def sweep(self, surface: float, start_along: float, lateral: float = 0.0):
        """One stroke into the dustpan: from ``start_along`` (m from the dustpan's centre out of its
        opening, toward the balls) and ``lateral`` (m) to the side of its axis, to inside the
        dustpan (its centre within LATERAL_MAX of the axis, clear of the walls). The brush's
        measured error is servoed out at the start and between segments of the stroke."""
        c, o = self.pan_frame()
        side = np.array([-o[1], o[0], 0.0])
        z = surface + SWEEP_CLEAR
        a = c + o * start_along + side * lateral
        a[2] = z
        end = c + o * (PAN_HALF[1] - INTO_PAN + BRUSH_HALF[1]) + side * float(np.clip(lateral, -LATERAL_MAX,
                                                                                      LATERAL_MAX))
        end[2] = z
        yield from self.brush_to(self.world.body_pos("brush") + np.array([0.0, 0.0, 0.06]))
        yield from self.brush_to(a + np.array([0.0, 0.0, 0.07]))
        yield from self.brush_to(a)
        yield from self.servo_brush(a)
        n = max(1, int(np.ceil(np.linalg.norm(end - a) / SEGMENT)))
        prev = a
        for k in range(1, n + 1):
            goal = a + (end - a) * k / n
            frames = int(np.ceil(np.linalg.norm(goal - prev) / SWEEP_SPEED * 30))
            yield from self.planner.move(palms={"right": self.planner.palms["right"] + (goal - prev)}, frames=frames)
            if k < n:
                yield from self.servo_brush(goal, tolerance=0.006)
            prev = goal
        yield from self.planner.stand(6)
        yield from self.planner.move(palms={"right": self.planner.palm_world("right") + np.array([0.0, 0.0, 0.10])})

    def script(self):
        w = self.world
        rec_pan, rec_brush = self.layout.records["dustpan"], self.layout.records["brush"]
        surface = float(self.layout.params["bed_height"])
        yield from self.stand_up()
        # 1. The brush (right hand), then the dustpan (left hand) after a side step.
        bar = w.geom_pos(rec_brush["bar_geom"])
        yield from self.walk_to(self.stance_for(bar, "right", 0.0))
        yield from self.grasp_top("right", "brush", lambda: self.world.geom_pos(rec_brush["bar_geom"]) + BAR_TOP,
                                  lift=0.10)
        bar = w.geom_pos(rec_pan["bar_geom"])
        yield from self.walk_to(self.stance_for(bar, "left", 0.0, lateral=0.22), carry=("right",))
        yield from self.grasp_top("left", "dustpan", lambda: self.world.geom_pos(rec_pan["bar_geom"]) + BAR_TOP,
                                  lift=0.0)
        # 2. Sweep: from beyond the farthest ball into the dustpan; again for any ball left out.
        for attempt in range(3):
            left = self.outside()
            if not left:
                break
            c, o = self.pan_frame()
            side = np.array([-o[1], o[0], 0.0])
            far = max(left, key=lambda b: float(np.dot(w.body_pos(b) - c, o)))  # out of the opening, farthest first
            along = float(np.dot(w.body_pos(far) - c, o))
            lateral = 0.0 if attempt == 0 else float(np.dot(w.body_pos(far) - c, side))
            yield from self.sweep(surface, along + BALL_RADIUS + BRUSH_HALF[1] + 0.03, lateral)
        if self.outside():
            raise ExpertFailure(f"balls left outside the dustpan: {self.outside()}")
        # 3. The brush out of the way (back over the bed, right of the dustpan), then lift the
        #    dustpan level, turn left and step to the basket with the dustpan over it.
        _, o = self.pan_frame()
        yield from self.planner.move(palms={"right": self.planner.palm_world("right") + 0.25 * o + np.array([0.0, 0.0,
                                                                                                             0.05])})
        up = self.planner.palm_world("left") + np.array([0.0, 0.0, CARRY_LIFT])
        yield from self.planner.move(palms={"left": up}, frames=60)
        basket = w.body_pos("basket")
        rim = basket[2] + self.layout.records["basket"]["regions"]["inside"]["half_size"][2] * 2
        yaw = float(np.pi / 2)
        pose = self.planner.corrected_pose()
        c, o = self.pan_frame()
        palm_h = to_heading(pose, w.palm_pos("left"))
        lip_h = to_heading(pose, c + o * PAN_HALF[1]) - palm_h  # the dustpan's lip from the palm, heading frame
        v = palm_h[:2] + lip_h[:2]
        cz, sz = np.cos(yaw), np.sin(yaw)
        stance = np.array([basket[0] - (cz * v[0] - sz * v[1]), basket[1] - (sz * v[0] + cz * v[1]), yaw])
        yield from self.walk_to(stance, carry=("left", "right"))
        # 4. The lip over the basket's centre, then tilt the open side down about the lip: the
        #    palm's normal turns away from the opening while the palm moves to keep the lip in place.
        yield from self.planner.stand(12)
        c, o = self.pan_frame()
        lip = c + o * PAN_HALF[1]
        pour = np.array([basket[0], basket[1], rim + DUMP_ABOVE])
        yield from self.planner.move(palms={"left": self.planner.palm_world("left") + (pour - lip)}, frames=30)
        yield from self.planner.stand(12)
        c, o = self.pan_frame()
        lip = c + o * PAN_HALF[1]
        r0 = lip - w.palm_pos("left")
        k = np.cross(DOWN, -o)
        k /= np.linalg.norm(k)
        err = w.palm_pos("left") - self.planner.palms["left"]  # the palm's tracking error, kept out of the pivot
        rot0 = self.planner.palm_rot_world("left")
        for i in range(1, TILT_FRAMES + 1):
            th = TILT * min_jerk(i / TILT_FRAMES)
            # The whole hand turns (not only its normal): a free twist about the normal would swing the lip.
            self.planner.rots["left"] = _rotation(k, th) @ rot0
            self.planner.palms["left"] = lip - err - _rotation(k, th) @ r0
            yield self.planner.emit(np.zeros(2), 0.0, sway=False)
        yield from self.poll(lambda: not any(self.world.body_pos(b)[2] > rim for b in self.balls()), 60, hold=20)
        yield from self.planner.stand(30)


def _rotation(axis, angle: float) -> np.ndarray:
    """Rodrigues: the (3, 3) rotation by angle about the unit axis."""
    k = np.asarray(axis, dtype=np.float64)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
