"""Helpers shared by the sim tests (imported by name: tests/conftest.py puts tests/sim on sys.path)."""

from __future__ import annotations

import numpy as np

from omega0.sim.scene import new_scene
from omega0.sim.tasks import make_task
from omega0.sim.world import World


def task_world(name: str, seed: int):
    """(task, layout, world): task `name` built with `seed` into a fresh scene, the world reset to its start."""
    task = make_task(name)
    spec = new_scene()
    layout = task.build(spec, np.random.default_rng(seed))
    world = World(spec)
    world.reset(base=layout.robot_start)
    if hasattr(task, "on_reset"):
        task.on_reset(world, layout)
    return task, layout, world
