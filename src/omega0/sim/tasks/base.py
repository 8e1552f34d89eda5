"""The Task interface of the household benchmark, and its layout record.

A task adds furniture and objects to an MjSpec that already holds the robot (attached first),
draws everything random from the rng it is given (object poses, the robot's start pose,
distractors, the named target), and reports its ordered progress stages from simulator state.

  build(spec, rng) -> Layout        randomized scene; the Layout records what was drawn
  instruction(layout) -> str        the language instruction of that layout
  check(world, layout) -> [bool]    current stage conditions (the env latches them)
  stages, time_limit_s, name

Stage names come verbatim from the paper's appendix (task_stages.yaml) for the paper's tasks.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, ClassVar

import mujoco
import numpy as np


@dataclass
class Layout:
    """What a task drew for one episode: JSON-serializable, enough for the checker and expert.

    robot_start: (x, y, yaw) pelvis start pose on the floor. records: the scene primitive
    records (names of bodies, joints, regions) by role. params: the drawn values (which cell,
    which fruits, which hand, ...).
    """

    task: str
    robot_start: tuple[float, float, float]
    records: dict[str, Any] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        def enc(o):
            if hasattr(o, "__dataclass_fields__"):
                return {k: getattr(o, k) for k in o.__dataclass_fields__}
            if isinstance(o, np.generic):
                return o.item()
            if isinstance(o, np.ndarray):
                return o.tolist()
            raise TypeError(f"Layout of task {self.task!r}: cannot serialize {type(o).__name__}")

        return json.dumps({"task": self.task, "robot_start": list(self.robot_start), "records": self.records,
                           "params": self.params}, default=enc, sort_keys=True)


class Task:
    """Base class: subclasses set the class attributes and implement the three methods."""

    name: ClassVar[str] = ""
    stages: ClassVar[list[str]] = []
    time_limit_s: ClassVar[float] = 60.0

    def build(self, spec: mujoco.MjSpec, rng: np.random.Generator) -> Layout:
        raise NotImplementedError

    def instruction(self, layout: Layout) -> str:
        raise NotImplementedError

    def check(self, world, layout: Layout) -> list[bool]:
        raise NotImplementedError

    @property
    def num_stages(self) -> int:
        return len(self.stages)

    def max_steps(self, fps: int = 30) -> int:
        return int(round(self.time_limit_s * fps))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, stages={len(self.stages)}, time_limit_s={self.time_limit_s})"
