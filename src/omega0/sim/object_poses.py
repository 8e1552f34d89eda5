"""Where the task's objects are, in the robot's heading frame (x forward, y left, z up, metres, from the pelvis).

The geometry under two users: the `g1_dex3_oracle` state (omega0.sim.env) and the labelled frames
that supervise vision (omega0.sim.object_labels, which runs the expert and so sits above the env).
"""

from __future__ import annotations

import numpy as np


def object_bodies(layout) -> list[str]:
    """The layout's task objects (records that name a body), in layout order."""
    names: list[str] = []
    for rec in layout.records.values():
        for r in rec if isinstance(rec, list) else [rec]:
            if isinstance(r, dict) and isinstance(r.get("body"), str) and r["body"] not in names:
                names.append(r["body"])
    if not names:
        raise ValueError(f"task {layout.task!r}: its layout records no object bodies to label")
    return names


def heading_frame_positions(world, bodies: list[str]) -> np.ndarray:
    """(len(bodies), 3) object positions in the robot's heading frame, relative to the pelvis."""
    x, y, yaw, z = world.base_pose()
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty((len(bodies), 3))
    for i, name in enumerate(bodies):
        dx, dy, dz = world.body_pos(name) - np.array([x, y, z])
        out[i] = (c * dx + s * dy, -s * dx + c * dy, dz)
    return out
