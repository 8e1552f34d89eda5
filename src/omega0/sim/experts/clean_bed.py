"""Expert for clean_bed: the right hand takes the brush by its T-bar and the robot side-steps left
to the dustpan (it lies on the mattress, open toward the balls); the brush is lowered just above the
mattress right of the rightmost ball and swept left along the row, over the dustpan's thin floor,
pushing the balls in (a ball left outside is swept again from behind it). Then the left hand takes the
dustpan by its T-bar (after the sweep: through the latent controller a held dustpan is lifted off the
mattress whenever the other arm moves), the brush rises out of the way, the dustpan is tipped open side
up (the balls roll against its back wall) and lifted to the pour's height; the robot turns left and
steps to the basket; the dustpan is levelled about its back edge and tipped slowly about its lip until
the balls roll out into the basket. Through the latent controller the brush's yaw, the dustpan's
orientation and its edges are measured and servoed out between phases.
"""

from __future__ import annotations

import numpy as np

from omega0.data.rotations import axis_angle_to_matrix, matrix_to_axis_angle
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
YAW_TOLERANCE = np.deg2rad(3.0)  # the brush's yaw off the stroke's normal, servoed out beyond this
LATERAL_MAX = PAN_INNER - BRUSH_HALF[0] - 0.01  # m: the brush's centre off the dustpan's axis, clear of its walls
INTO_PAN = 0.085  # m: the brush's leading face ends this far past the dustpan's lip
RAISE = 0.15  # m: the free left hand raised this much before it reaches for the dustpan
CARRY_CLEAR = 0.08  # m: the lifted dustpan's back edge at least this far above the mattress
CARRY_TILT = np.deg2rad(30.0)  # the dustpan's open side tipped up this much while carried
CARRY_TILT_FRAMES = 30
DUMP_ABOVE = 0.06  # m: the dustpan's lip above the basket's rim before tilting
POUR_BACK = 0.09  # m: the lip this far back from the basket's centre (inside its near rim)
TILT = np.deg2rad(60.0)  # final tilt of the dustpan (its open side down)
TILT_FRAMES = 120
LEVEL_FRAMES = 45  # the carry tilt taken out, about the back edge
POUR_SERVOS = 3  # at most this many corrections of the held dustpan's measured pose per servo
POUR_TOLERANCE = 0.015  # m
TILT_PHASES = 3  # the tilt stops this many times minus one to servo the lip back over the basket
TILT_SETTLE = 10  # frames held before the lip is measured
TURN_FRAMES = 240  # the turn in place toward the basket, at most
TURN_GAIN = 0.7  # of the dustpan's measured orientation error corrected at each stop
TURN_TOLERANCE = np.deg2rad(4.0)


class CleanBedExpert(ScriptedExpert):
    task_name = "clean_bed"
    # The shipped codec's encoder fits this low, two-handed workspace poorly: through its latent the joints
    # miss the reference by ~0.05 rad each (scripts/held_shake.py; inverted: 0.003), which puts the brush and
    # the dustpan off the script's plan and lets balls out (22 of 30 seeds against 30 of 30, README).
    latent_source = "invert"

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

    def lip(self) -> np.ndarray:
        """The midpoint of the dustpan's open edge in the world (the point it pours over)."""
        return self.world.body_pos("dustpan") + self.world.body_mat("dustpan") @ np.array([0.0, -PAN_HALF[1], 0.0])

    def turn_off(self, side: str, want, body: str = "dustpan") -> np.ndarray:
        """The held body's measured orientation error against ``want`` (world, (3, 3)) as a rotation
        vector; TURN_GAIN of it is taken out of the hand's commanded orientation (which is set)."""
        off = matrix_to_axis_angle(self.world.body_mat(body) @ np.asarray(want).T)
        fix = axis_angle_to_matrix(-TURN_GAIN * off)
        if self.planner.palm_frame[side] == "body":  # a carried hand's orientation is in the heading frame
            rz = axis_angle_to_matrix(np.array([0.0, 0.0, self.planner.corrected_pose()[2]]))
            fix = rz.T @ fix @ rz
        self.planner.rots[side] = fix @ self.planner.rots[side]
        return off

    def brush_to(self, goal, frames=None):
        """Move the palm so that the brush's block (bottom centre, the body's origin) goes to goal."""
        offset = self.world.body_pos("brush") - self.world.palm_pos("right")  # fixed by the weld
        yield from self.planner.move(palms={"right": np.asarray(goal, dtype=np.float64) - offset}, frames=frames)

    def servo_brush(self, goal, side, tolerance: float = 0.004):
        """Cancel the brush's measured position error, and its yaw off the stroke's normal ``side``
        (through the latent controller the free twist of the hand turns the brush, and a turned brush
        pushes the balls along its face and out past its end)."""
        yield from self.planner.stand(12)
        bx = self.world.body_mat("brush")[:, 0]
        yaw = float(np.arctan2(np.cross(side, bx)[2], bx @ side))
        yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2  # the block is symmetric
        if abs(yaw) > YAW_TOLERANCE:
            rot = self.planner.rots["right"]
            rot = self.planner.palm_rot_world("right") if rot is None else rot
            self.planner.rots["right"] = axis_angle_to_matrix(np.array([0.0, 0.0, -yaw])) @ rot
        err = self.world.body_pos("brush") - np.asarray(goal, dtype=np.float64)
        if np.linalg.norm(err) > tolerance or abs(yaw) > YAW_TOLERANCE:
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
        yield from self.servo_brush(a, side)
        n = max(1, int(np.ceil(np.linalg.norm(end - a) / SEGMENT)))
        prev = a
        for k in range(1, n + 1):
            goal = a + (end - a) * k / n
            frames = int(np.ceil(np.linalg.norm(goal - prev) / SWEEP_SPEED * 30))
            yield from self.planner.move(palms={"right": self.planner.palms["right"] + (goal - prev)}, frames=frames)
            if k < n:
                yield from self.servo_brush(goal, side, tolerance=0.006)
            prev = goal
        yield from self.planner.stand(6)
        yield from self.planner.move(palms={"right": self.planner.palm_world("right") + np.array([0.0, 0.0, 0.10])})

    def script(self):
        rec_pan = self.layout.records["dustpan"]
        surface = float(self.layout.params["bed_height"])
        yield from self.stand_up()
        yield from self._take_tools()
        yield from self._sweep_into_pan(surface, rec_pan)
        basket, rim = yield from self._carry_to_basket(surface)
        yield from self._pour(basket, rim)

    def _take_tools(self):
        w = self.world
        rec_pan, rec_brush = self.layout.records["dustpan"], self.layout.records["brush"]
        # 1. The brush (right hand), then the dustpan (left hand) after a side step.
        bar = w.geom_pos(rec_brush["bar_geom"])
        yield from self.walk_to(self.stance_for(bar, "right", 0.0))
        yield from self.grasp_top("right", "brush", lambda: self.world.geom_pos(rec_brush["bar_geom"]) + BAR_TOP,
                                  lift=0.10)
        bar = w.geom_pos(rec_pan["bar_geom"])
        yield from self.walk_to(self.stance_for(bar, "left", 0.0, lateral=0.22), carry=("right",))

    def _sweep_into_pan(self, surface: float, rec_pan: dict):
        w = self.world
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
        # The free left hand hangs beside the dustpan: straight up first, clear of its wall (through the
        # latent controller a hand rising and reaching at once drags its fingers over the wall).
        yield from self.planner.move(palms={"left": self.planner.palm_world("left") + np.array([0.0, 0.0, RAISE])})
        yield from self.planner.stand(10)
        yield from self.grasp_top("left", "dustpan", lambda: self.world.geom_pos(rec_pan["bar_geom"]) + BAR_TOP,
                                  lift=0.0)

    def _carry_to_basket(self, surface: float):
        """The brush aside, the dustpan lifted tipped up, turned and stepped over the basket; (basket, rim)."""
        w = self.world
        # 3. The brush out of the way (back over the bed, right of the dustpan), then lift the
        #    dustpan with its open side tipped up (the balls roll against its back wall), turn left
        #    and step to the basket with the dustpan over it.
        o, k, level = self.pan_axes()
        yield from self.planner.move(palms={"right": self.planner.palm_world("right") + 0.25 * o + np.array([0.0, 0.0,
                                                                                                             0.05])})
        rot0 = self.planner.palm_rot_world("left")
        for i in range(1, CARRY_TILT_FRAMES + 1):  # tipped up on the mattress, about its back wall's bar
            self.planner.rots["left"] = axis_angle_to_matrix(-CARRY_TILT * min_jerk(i / CARRY_TILT_FRAMES) * k) @ rot0
            yield self.planner.emit(np.zeros(2), 0.0, sway=False)
        # Lifted to the height the pour begins at (its back edge over the basket's rim; see 4), so that
        # no large move is left to make over the basket.
        basket = w.body_pos("basket")
        rim = basket[2] + self.layout.records["basket"]["regions"]["inside"]["half_size"][2] * 2
        lift = max(rim + DUMP_ABOVE, surface + CARRY_CLEAR) - self.back()[2]
        up = self.planner.palm_world("left") + np.array([0.0, 0.0, lift])
        yield from self.planner.move(palms={"left": up}, frames=60)
        # held tipped: the codec turns it about other axes too
        yield from self.hold_tilt(axis_angle_to_matrix(-CARRY_TILT * k) @ level)
        yaw = float(np.pi / 2)
        pose = self.planner.corrected_pose()
        c, o = self.pan_frame()
        # The stance puts the dustpan's back edge where the pour begins (see 4), the lip toward the
        # basket's centre: the carried offsets (heading frame) turned to the final heading.
        back_h = to_heading(pose, self.back())
        o_h = to_heading(pose, c + o) - to_heading(pose, c)
        cz, sz = np.cos(yaw), np.sin(yaw)
        turn = np.array([[cz, -sz], [sz, cz]])
        back_goal = basket[:2] - (POUR_BACK + 2 * PAN_HALF[1]) * (turn @ o_h[:2])
        stance = np.r_[back_goal - turn @ back_h[:2], yaw]
        # Turn in place first, then the dustpan's tilt is servoed again (turning swings it), then step.
        # (Through the latent controller a carrying turn can hunt about its goal heading: the turn is
        # given a few seconds; the step after it and the servos take out what is left.)
        for side in ("left", "right"):
            self.planner.carry(side)
        yield from self.planner.walk_to(np.array([pose[0], pose[1], yaw]), max_frames=TURN_FRAMES)
        _, k, level = self.pan_axes()
        yield from self.hold_tilt(axis_angle_to_matrix(-CARRY_TILT * k) @ level)
        yield from self.walk_to(stance, carry=("left", "right"))
        return basket, rim

    def _pour(self, basket: np.ndarray, rim: float):
        # 4. The pour. Levelled first about the dustpan's back edge, where the balls rest (a turn
        #    about the lip would lift them and fling them out), the lip low over the basket and well
        #    inside its near rim; then tipped slowly about the lip, so the balls roll out at a gentle
        #    slope and drop in. Through the latent controller the dustpan lands cm off its target and
        #    turned: its orientation and its edges are measured and servoed out between phases.
        self.planner.uncarry("left")
        yield from self.planner.stand(12)
        o, k, level = self.pan_axes()
        carried = axis_angle_to_matrix(-CARRY_TILT * k) @ level
        centre = np.array([basket[0], basket[1], rim + DUMP_ABOVE])
        pour = centre - POUR_BACK * o
        back_goal = pour - 2 * PAN_HALF[1] * o  # where the back edge must be for the levelled lip to be at pour
        yield from self.servo_dustpan(carried, back_goal, self.back, frames=40)
        yield from self.turn_about(self.back(), k, CARRY_TILT, LEVEL_FRAMES)
        yield from self.planner.stand(12)
        yield from self.servo_dustpan(level, pour, self.pour_point, frames=30)
        done = 0.0
        for phase in range(1, TILT_PHASES + 1):
            to = TILT * phase / TILT_PHASES
            yield from self.turn_about(self.lip(), k, to - done, TILT_FRAMES // TILT_PHASES)
            done = to
            yield from self.planner.stand(TILT_SETTLE)
            if phase < TILT_PHASES:
                self.turn_off("left", axis_angle_to_matrix(done * k) @ level)
                miss = pour - self.pour_point()
                miss[2] = 0.0
                if np.linalg.norm(miss) > POUR_TOLERANCE:
                    yield from self.planner.move(palms={"left": self.planner.palms["left"] + miss}, frames=15)
        yield from self.poll(lambda: not any(self.world.body_pos(b)[2] > rim for b in self.balls()), 60, hold=20)
        yield from self.planner.stand(30)

    def pan_axes(self):
        """The dustpan's opening direction (unit, horizontal), the axis along its lip that tilts it (a
        positive turn tips the open side down) and its level orientation (world, (3, 3))."""
        _, o = self.pan_frame()
        k = np.cross(DOWN, -o)
        k /= np.linalg.norm(k)
        level = np.stack([np.cross(-o, [0.0, 0.0, 1.0]), -o, [0.0, 0.0, 1.0]], axis=1)
        return o, k, level

    def hold_tilt(self, want):
        """Up to POUR_SERVOS corrections of the held dustpan's orientation against ``want``, each after a
        settle, until it is within TURN_TOLERANCE."""
        for _ in range(POUR_SERVOS):
            yield from self.planner.stand(12)
            if np.linalg.norm(self.turn_off("left", want)) < TURN_TOLERANCE:
                return

    def servo_dustpan(self, want, goal, point, frames: int):
        """Up to POUR_SERVOS corrections of the held dustpan's orientation against ``want`` (world,
        (3, 3)) and of its point ``point()`` against the world point ``goal``."""
        for _ in range(POUR_SERVOS):
            off = self.turn_off("left", want)
            miss = goal - point()
            if np.linalg.norm(miss) < POUR_TOLERANCE and np.linalg.norm(off) < TURN_TOLERANCE:
                return
            yield from self.planner.move(palms={"left": self.planner.palms["left"] + miss}, frames=frames)
            yield from self.planner.stand(12)

    def pour_point(self) -> np.ndarray:
        """The point of the lip the balls will roll over: the lip's midpoint moved along it to the held
        balls' mean place across the dustpan (they gather to one side, and the dustpan's opening is as
        wide as the basket)."""
        w = self.world
        rot, pos = w.body_mat("dustpan"), w.body_pos("dustpan")
        across = [float((rot.T @ (w.body_pos(b) - pos))[0]) for b in self.balls()]
        return self.lip() + rot[:, 0] * float(np.mean(across))

    def back(self) -> np.ndarray:
        """The midpoint of the dustpan's back edge, on its floor, in the world (where carried balls rest)."""
        return self.world.body_pos("dustpan") + self.world.body_mat("dustpan") @ np.array([0.0, PAN_HALF[1], 0.0])

    def turn_about(self, pivot, axis, angle: float, frames: int):
        """Turn the left hand's whole orientation by ``angle`` about the world ``axis`` while its palm
        moves so that the held body's point ``pivot`` stays put (its tracking error kept out)."""
        r0 = np.asarray(pivot) - self.world.palm_pos("left")
        err = self.world.palm_pos("left") - self.planner.palms["left"]
        rot0 = self.planner.rots["left"]
        for i in range(1, frames + 1):
            rot = axis_angle_to_matrix(angle * min_jerk(i / frames) * np.asarray(axis, dtype=np.float64))
            # The whole hand turns (not only its normal): a free twist about the normal would swing the body.
            self.planner.rots["left"] = rot @ rot0
            self.planner.palms["left"] = pivot - err - rot @ r0
            yield self.planner.emit(np.zeros(2), 0.0, sway=False)
