"""Privileged scripted experts, one per task: ``make_expert(task_name, world, layout, rng)``."""

from __future__ import annotations

import numpy as np

from omega0.registry import lookup
from omega0.sim.experts.arrange_fruit_in_the_closet import ArrangeFruitExpert
from omega0.sim.experts.base import WINDOW, ExpertFailure, ScriptedExpert
from omega0.sim.experts.clean_bed import CleanBedExpert
from omega0.sim.experts.mop_floor import MopFloorExpert
from omega0.sim.experts.pick_and_place import PickAndPlaceExpert
from omega0.sim.experts.pick_clothes_from_washing_machine import PickClothesFromWashingMachineExpert
from omega0.sim.experts.pick_garbage import PickGarbageExpert
from omega0.sim.experts.put_apple_and_close_drawer import PutAppleAndCloseDrawerExpert
from omega0.sim.experts.put_clothes_into_bucket import PutClothesIntoBucketExpert
from omega0.sim.experts.retrieve_from_fridge import RetrieveFromFridgeExpert
from omega0.sim.experts.washing_machine import WashingMachineExpert
from omega0.sim.experts.wipe_table import WipeTableExpert
from omega0.sim.tasks import make_task

EXPERTS: dict[str, type[ScriptedExpert]] = {
    cls.task_name: cls
    for cls in (PickAndPlaceExpert, ArrangeFruitExpert, PutAppleAndCloseDrawerExpert, WipeTableExpert,
                PickGarbageExpert, RetrieveFromFridgeExpert, PutClothesIntoBucketExpert,
                WashingMachineExpert, PickClothesFromWashingMachineExpert, MopFloorExpert, CleanBedExpert)
}


def make_expert(task_name: str, world, layout, rng: np.random.Generator | None = None,
                stance_jitter: float = 0.0, takeover: bool = False) -> ScriptedExpert:
    """The scripted expert of a task, bound to a freshly reset world and its layout.

    ``stance_jitter`` (m): see :meth:`ScriptedExpert.jittered` (pick_and_place's grasp stance).
    ``takeover``: the world is mid-episode (another driver ran it); the expert re-plans from its state
    (ScriptedExpert, "Taking over"); a task whose expert cannot (``supports_takeover`` false) is refused."""
    cls = lookup(EXPERTS, task_name, "expert task")
    if takeover and not cls.supports_takeover:
        raise ValueError(f"the {task_name!r} expert cannot take over mid-episode yet (experts that can: "
                         f"{sorted(t for t, c in EXPERTS.items() if c.supports_takeover)})")
    kw = {"takeover": True} if takeover else {}
    return cls(make_task(task_name), world, layout, rng if rng is not None else np.random.default_rng(0),
               stance_jitter=stance_jitter, **kw)


def takeover_tasks() -> list[str]:
    """The tasks whose expert can take over mid-episode (DAgger, omega0.eval.dagger)."""
    return sorted(t for t, c in EXPERTS.items() if c.supports_takeover)


__all__ = ["EXPERTS", "takeover_tasks", "ExpertFailure", "ScriptedExpert", "WINDOW", "make_expert"]
