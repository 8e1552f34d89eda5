"""Grasping in the World (step 3 of World.apply_target): a hand whose command crosses the threshold while
its palm is near a graspable body welds that body to the hand at the palm; opening the hand, or a weld
stretched too far, releases it; a released object collides with the robot again once clear of it.

`Grasping` is a part of World (its base class): its methods read the World's model, data, config and
the grasp bookkeeping World.__init__ sets up (_grasps, _command, _pending, the graspable bodies and
their geoms, the weld equality ids, the palm probes).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco
import numpy as np

from omega0.sim import robot as R

log = logging.getLogger("omega0.sim.world")
SIDES = ("left", "right")


@dataclass
class _Grasp:
    body: int = -1  # welded body id, -1 if none
    eq: int = -1
    closed_steps: int = 1 << 30  # steps since the command crossed the threshold


class Grasping:
    """World's grasp welds and releases (see the module docstring)."""

    def _update_grasps(self, command: np.ndarray) -> None:
        thr = self.config.grasp_threshold
        for side in range(2):
            g = self._grasps[side]
            closing = command[side] > thr
            if closing and self._command[side] <= thr:
                g.closed_steps = 0
            elif closing:
                g.closed_steps += 1
            if g.body >= 0 and not closing:
                self._release(side)
            elif g.body < 0 and closing and g.closed_steps <= self.config.grasp_window_steps:
                body = self._nearest_graspable(side)
                if body >= 0:
                    self._weld(side, body)
        self._command = np.clip(command, 0.0, 1.0).copy()

    def _nearest_graspable(self, side: int) -> int:
        m, d = self.model, self.data
        best, best_d = -1, self.config.grasp_distance
        palm = d.site_xpos[self.idx.palm_sites[side]]
        held = {g.body for g in self._grasps}
        for body in self.graspable.values():
            if body in held:
                continue
            if np.linalg.norm(d.xpos[body] - palm) > 1.5:  # cheap reject before exact distances
                continue
            for geom in self._body_geoms[body]:
                dist = mujoco.mj_geomDistance(m, d, int(self._probe[side]), int(geom), best_d + 0.01, None)
                dist += float(m.geom_size[self._probe[side], 0])  # probe radius -> distance from the palm site
                if dist < best_d:
                    best, best_d = body, dist
        return best

    def _weld(self, side: int, body: int) -> None:
        m, d = self.model, self.data
        name = m.body(body).name
        eq = self._eq[(side, name)]
        hand = self.idx.palm_bodies[side]
        # The weld point is the palm site: anchor = its position in the object's frame, relpos = its
        # position in the hand's frame, relquat = the object's orientation in the hand's frame
        # (MuJoCo's weld semantics), so activation holds the current relative pose exactly.
        palm = d.site_xpos[self.idx.palm_sites[side]]
        r1 = d.xmat[hand].reshape(3, 3)
        r2 = d.xmat[body].reshape(3, 3)
        q1inv = np.zeros(4)
        mujoco.mju_negQuat(q1inv, d.xquat[hand])
        relquat = np.zeros(4)
        mujoco.mju_mulQuat(relquat, q1inv, d.xquat[body])
        m.eq_data[eq, 0:3] = r2.T @ (palm - d.xpos[body])
        m.eq_data[eq, 3:6] = r1.T @ (palm - d.xpos[hand])
        m.eq_data[eq, 6:10] = relquat
        # torquescale: free objects are held rigidly; articulated parts (door, drawer) only by position
        # (the weld acts as a ball joint at the palm), so a door swings about its hinge while held
        m.eq_data[eq, 10] = 1.0 if body in self._free_bodies else 0.0
        d.eq_active[eq] = 1
        geoms = self._body_geoms[body]
        m.geom_conaffinity[geoms] = self._conaff0[geoms] & ~R.ROBOT_BIT
        self._pending.pop(body, None)
        self._grasps[side] = _Grasp(body, eq, self._grasps[side].closed_steps)
        log.debug("grasp: %s hand welded %s", SIDES[side], name)

    def _release(self, side: int) -> None:
        g = self._grasps[side]
        self.data.eq_active[g.eq] = 0
        if all(o.body != g.body for i, o in enumerate(self._grasps) if i != side):
            self._pending[g.body] = side
        log.debug("grasp: %s hand released %s", SIDES[side], self.model.body(g.body).name)
        self._grasps[side] = _Grasp(closed_steps=g.closed_steps)

    def _break_overstretched(self) -> None:
        """A hand cannot hold what is held back: release welds stretched past ``grasp_break_distance``."""
        d = self.data
        for side, g in enumerate(self._grasps):
            if g.body < 0:
                continue
            anchor = d.xpos[g.body] + d.xmat[g.body].reshape(3, 3) @ self.model.eq_data[g.eq, 0:3]
            if np.linalg.norm(anchor - d.site_xpos[self.idx.palm_sites[side]]) > self.config.grasp_break_distance:
                log.debug("grasp: %s hand's hold on %s broke", SIDES[side], self.model.body(g.body).name)
                self._release(side)

    def _update_pending(self) -> None:
        """Restore robot collision of released objects once no robot geom overlaps them."""
        for body in list(self._pending):
            if self._clear_of_robot(body):
                geoms = self._body_geoms[body]
                self.model.geom_conaffinity[geoms] = self._conaff0[geoms]
                del self._pending[body]

    def _clear_of_robot(self, body: int) -> bool:
        m, d, margin = self.model, self.data, self.config.release_clearance
        for g in self._body_geoms[body]:
            if not self._conaff0[g] & R.ROBOT_BIT:
                continue
            near = np.linalg.norm(d.geom_xpos[self._robot_colliders] - d.geom_xpos[g], axis=1) \
                < m.geom_rbound[self._robot_colliders] + m.geom_rbound[g] + margin
            for r in self._robot_colliders[near]:
                if mujoco.mj_geomDistance(m, d, int(r), int(g), margin, None) < margin:
                    return False
        return True

    def held_object(self, side: str | int) -> str | None:
        """Name of the body welded to a hand ('left'/'right' or 0/1), or None."""
        s = SIDES.index(side) if isinstance(side, str) else int(side)
        b = self._grasps[s].body
        return None if b < 0 else self.model.body(b).name
