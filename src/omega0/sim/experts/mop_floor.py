"""Expert for mop_floor: take the standing mop's pole in the right hand (palm down, the hand
beside the pole), pull it out of the holder's clip toward the body, then for each stain step
beside it and sweep the mop's head side to side across it, touching the floor; the head's
measured error is servoed out before each set of strokes.

The planner constrains a palm's normal only (the wrist may turn about it), and the rigid grasp
carries the 1.2 m mop: with the palm normal along the pole (down), that free turn spins the mop
about its own axis instead of tilting it.
SIMPLIFICATION (stated): a palm-down hold beside the pole (the weld grasp needs no wrap).
"""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import DOWN, ScriptedExpert
from omega0.sim.motion.planner import se2_compose

GRIP_Z = 0.85  # m: where the hand takes the pole (the standing palm height)
GRIP = np.array([-0.015, 0.035, 0.0])  # palm site from the pole's axis: the open fingers and thumb clear it
HEAD_Z = 0.022  # m: the head's centre while mopping (it rests at 0.025: a light press)


class MopFloorExpert(ScriptedExpert):
    task_name = "mop_floor"
    stroke_speed = 0.15  # m/s along a stroke (the World needs > 2 mm per step)

    def head(self) -> np.ndarray:
        return self.world.geom_pos(self.layout.records["mop"]["geom"])

    def servo_head(self, side: str, goal, tolerance: float = 0.005):
        """Cancel the head's measured error from ``goal`` with one palm correction."""
        yield from self.planner.stand(12)
        err = self.head() - np.asarray(goal, dtype=np.float64)
        if np.linalg.norm(err) > tolerance:
            yield from self.planner.move(palms={side: self.planner.palms[side] - err}, frames=8)

    def script(self):
        side = "right"
        yield from self.stand_up()
        pole = self.world.body_pos("mop")
        grip = np.array([pole[0], pole[1], GRIP_Z]) + GRIP
        yield from self.walk_to(self.stance_for(grip, side, 0.0, lateral=0.18))
        # From behind at the grip's height, beside the pole: the forward fingers pass left of it,
        # the hanging thumb right of it; a touch in the last cm pushes it into the clip's back.
        pole = self.world.body_pos("mop")
        grip = np.array([pole[0], pole[1], GRIP_Z]) + GRIP
        yield from self.planner.move(palms={side: grip + np.array([-0.14, 0.0, 0.0])}, normals={side: DOWN},
                                     hand={side: 0.0})
        yield from self.planner.move(palms={side: grip})
        yield from self.servo(side, grip)
        yield from self.planner.set_hand(side, 1.0, frames=4)
        yield from self.wait_until(lambda: self.held(side) == "mop", 30, "the right hand holds the mop")
        # Out of the clip (open toward the robot), the head just clear of the floor.
        yield from self.planner.move(palms={side: self.planner.palm_world(side) + np.array([-0.18, 0.0, 0.03])})
        # Sideways clear of the holder before walking on (the mop collides with furniture).
        yield from self.walk_to(se2_compose(self.planner.corrected_pose(), np.array([-0.05, 0.32, 0.0])), carry=(side,))
        stains = sorted(self.layout.records["stains"], key=lambda s: np.hypot(*(np.asarray(s["pos"][:2]) - pole[:2])))
        for st in stains:
            if self.world.stain(st["name"]) <= 0.0:
                continue
            c = np.asarray(st["pos"], dtype=np.float64)
            half = float(st["radius"]) + 0.02
            offset = self.head() - self.world.palm_pos(side)  # fixed by the weld (up to the pole's tilt)
            goal = c + np.array([0.0, 0.0, HEAD_Z])
            yield from self.walk_to(self.stance_for(goal - offset, side, 0.0, lateral=0.16), carry=(side,))
            a, b = goal + np.array([0.0, half, 0.0]), goal - np.array([0.0, half, 0.0])
            offset = self.head() - self.world.palm_pos(side)
            yield from self.planner.move(palms={side: a - offset + np.array([0.0, 0.0, 0.04])})
            yield from self.planner.move(palms={side: a - offset})
            yield from self.servo_head(side, a)
            pa = self.planner.palms[side].copy()  # the servoed palm target for the head at a
            yield from self.scrub(side, pa, pa + (b - a), st["name"], self.stroke_speed)
            yield from self.planner.move(palms={side: self.planner.palm_world(side) + np.array([0.0, 0.0, 0.04])})
        yield from self.planner.stand(10)
