"""The robot loop: observe, act, command the controller, at the controller's rate."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from omega0.data.keys import STATE
from omega0.embodiment import LATENT_DIM
from omega0.runtime.safety import SafetyStop

logger = logging.getLogger(__name__)


@dataclass
class LoopStats:
    steps: int = 0
    overruns: int = 0  # steps that took longer than 1/fps (realtime only)
    step_s: list[float] = field(default_factory=list)
    stopped: str | None = None  # why the loop stopped early (SafetyStop), None if it ran out
    actions: list[np.ndarray] = field(default_factory=list)


class RobotLoop:
    """Drives `executor` + `controller` for one episode.

    `observe(state) -> observation` adds the camera images (and anything else the policy
    reads) to the controller's state; on a robot it grabs the latest frames. With
    `realtime` the loop sleeps to hold `controller.fps` and counts overruns; without it
    the loop runs as fast as it can (simulation, tests).
    """

    def __init__(self, executor, controller, observe: Callable[[np.ndarray], dict[str, Any]],
                 realtime: bool = True, record_actions: bool = False,
                 clock: Callable[[], float] = time.perf_counter, sleep: Callable[[float], None] = time.sleep) -> None:
        if abs(float(executor.config.fps) - float(controller.fps)) > 1e-6:
            raise ValueError(f"executor runs at {executor.config.fps} Hz but the controller at {controller.fps} Hz")
        policy_emb = getattr(getattr(executor.policy, "norm_stats", None), "embodiment", None)
        policy_emb = getattr(policy_emb, "name", policy_emb)
        if policy_emb is not None and policy_emb != controller.embodiment:
            raise ValueError(f"the policy was trained for embodiment {policy_emb!r} but the controller "
                             f"drives {controller.embodiment!r}")
        self.executor, self.controller, self.observe = executor, controller, observe
        self.realtime, self.record_actions = realtime, record_actions
        self.clock, self.sleep = clock, sleep  # the control rate's time (tests pass a fake clock)

    def run(self, task: str, max_steps: int, initial_state: np.ndarray | None = None,
            should_stop: Callable[[], bool] | None = None) -> LoopStats:
        stats = LoopStats()
        period = 1.0 / float(self.controller.fps)
        self.executor.reset(task)
        state = self.controller.reset(initial_state)
        next_time = self.clock()
        try:
            for _ in range(max_steps):
                if should_stop is not None and should_stop():
                    break
                start = self.clock()
                obs = dict(self.observe(state))
                obs.setdefault(STATE, state)
                action = self.executor.act(obs)
                state = self.controller.step(action[:LATENT_DIM], action[LATENT_DIM:])
                if self.record_actions:
                    stats.actions.append(action)
                stats.steps += 1
                stats.step_s.append(self.clock() - start)
                if self.realtime:
                    next_time += period
                    slack = next_time - self.clock()
                    if slack > 0:
                        self.sleep(slack)
                    else:
                        stats.overruns += 1
                        next_time = self.clock()  # do not try to catch up with a burst
        except SafetyStop as exc:
            logger.error("robot loop stopped: %s", exc)
            stats.stopped = str(exc)
        return stats
