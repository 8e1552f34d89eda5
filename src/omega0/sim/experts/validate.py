"""Run an expert straight through the World (no codec) and report its latched stages.

This is how the experts are validated here (``omega0.sim.env.HouseholdEnv.step_target``,
rendering off); SIM-CONTROLLER's rollouts measure them again through the latent controller.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from omega0.sim.env import HouseholdEnv
from omega0.sim.experts import make_expert

log = logging.getLogger(__name__)


@dataclass
class ExpertTrial:
    task: str
    seed: int
    stages: list[int]
    steps: int
    failure: str | None

    @property
    def success(self) -> bool:
        return bool(self.stages) and all(self.stages)


def run_expert(task_name: str, seed: int, max_steps: int | None = None, env=None,
               stance_jitter: float = 0.0) -> ExpertTrial:
    """One expert episode on ``seed`` through ``env.step_target`` (an env is made if not given)."""
    own = env is None
    env = env or HouseholdEnv(task_name, render=False)
    try:
        env.reset(seed=seed)
        expert = make_expert(task_name, env.world, env.layout, np.random.default_rng(seed + 1),
                             stance_jitter=stance_jitter)
        limit = env.max_steps if max_steps is None else max_steps
        info = env.info()
        for _ in range(limit):
            ref = expert.reference(env.world)
            _, _, terminated, truncated, info = env.step_target(ref[0])
            if terminated or truncated or (expert.done and expert.failure is not None):
                break
        return ExpertTrial(task_name, seed, list(info["stages"]), int(info["steps"]), expert.failure)
    finally:
        if own:
            env.close()


def success_rate(task_name: str, seeds) -> tuple[float, list[ExpertTrial]]:
    trials = [run_expert(task_name, int(s)) for s in seeds]
    return float(np.mean([t.success for t in trials])), trials
