"""The household tasks: a registry of :class:`~omega0.sim.tasks.base.Task` classes by name."""

from __future__ import annotations

from omega0.registry import lookup
from omega0.sim.tasks.arrange_fruit_in_the_closet import ArrangeFruitInTheCloset
from omega0.sim.tasks.base import Layout, Task
from omega0.sim.tasks.clean_bed import CleanBed
from omega0.sim.tasks.mop_floor import MopFloor
from omega0.sim.tasks.pick_and_place import PickAndPlace
from omega0.sim.tasks.pick_clothes_from_washing_machine import PickClothesFromWashingMachine
from omega0.sim.tasks.pick_garbage import PickGarbage
from omega0.sim.tasks.put_apple_and_close_drawer import PutAppleAndCloseDrawer
from omega0.sim.tasks.put_clothes_into_bucket import PutClothesIntoBucket
from omega0.sim.tasks.retrieve_from_fridge import RetrieveFromFridge
from omega0.sim.tasks.washing_machine import WashingMachine
from omega0.sim.tasks.wipe_table import WipeTable

TASKS: dict[str, type[Task]] = {
    cls.name: cls
    for cls in (PickAndPlace, ArrangeFruitInTheCloset, PutAppleAndCloseDrawer, WipeTable, PickGarbage,
                RetrieveFromFridge, PutClothesIntoBucket, WashingMachine, PickClothesFromWashingMachine, MopFloor,
                CleanBed)
}


def make_task(name: str) -> Task:
    """A fresh task object by name; an unknown name suggests the closest one."""
    return lookup(TASKS, name, "task")()


__all__ = ["Layout", "TASKS", "Task", "make_task"]
