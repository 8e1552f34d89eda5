"""Expert for wipe_table: top-grasp the cloth, then for each mark step beside it and wipe
side-to-side strokes across it with the cloth held just above the table surface."""

from __future__ import annotations

import numpy as np

from omega0.sim.experts.base import ScriptedExpert

CLOTH_HALF = 0.008


class WipeTableExpert(ScriptedExpert):
    task_name = "wipe_table"
    stroke_speed = 0.15  # m/s along a stroke (the World needs > 2 mm per step)

    def script(self):
        side = self.layout.params["side"]
        yield from self.stand_up()
        cloth = self.world.body_pos("cloth")
        yield from self.walk_to(self.stance_for(cloth, side, 0.0))
        # Thin cloth: the palm site stops over the cloth's rear part so the thumb, which hangs
        # below and behind the palm, comes down behind the cloth instead of dragging it.
        yield from self.grasp_top(side, "cloth", lambda: self.world.body_pos("cloth") + np.array([0, 0, CLOTH_HALF]),
                                  clearance=0.03, lift=0.08, ahead=-0.055)
        # Marks nearest the cloth first.
        stains = sorted(self.layout.records["stains"], key=lambda s: abs(s["pos"][1] - cloth[1]))
        for st in stains:
            if self.world.stain(st["name"]) <= 0.0:
                continue
            c = np.asarray(st["pos"], dtype=np.float64)
            r = float(st["radius"])
            yield from self.walk_to(self.stance_for(c, side, 0.0, lateral=0.10), carry=(side,))
            offset = self.world.body_pos("cloth") - self.world.palm_pos(side)  # fixed by the weld
            surface = c + np.array([0.0, 0.0, CLOTH_HALF + 0.006]) - offset
            half = r + 0.03
            a, b = surface + np.array([0.0, half, 0.0]), surface - np.array([0.0, half, 0.0])
            yield from self.planner.move(palms={side: a + np.array([0.0, 0.0, 0.05])})
            yield from self.planner.move(palms={side: a})
            yield from self.scrub(side, a, b, st["name"], self.stroke_speed)
            yield from self.planner.move(palms={side: self.planner.palm_world(side) + np.array([0.0, 0.0, 0.06])})
        yield from self.planner.stand(10)
