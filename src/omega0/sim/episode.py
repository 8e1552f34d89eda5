"""One episode loop for every driver of the simulated household, and the task expert as a driver.

    obs_0 = env.reset(seed)
    for t in 0 .. limit-1:                    observe(obs_t)
        a_t = act(obs_t)                      None: the driver has finished
        obs_t+1 = env.step(a_t)               [latent 64, hand 2] through the latent controller,
                                              or env.step_target(a_t) for a WholeBodyTarget
        after_step(obs_t+1)
        stop once terminated or truncated
    observe(obs_last)

Drivers: `ExpertDriver` (the task expert, its reference encoded by the motion codec as
teleoperation goes through SONIC, or by the decoder's inversion where the expert says so, or
tracked raw), `replay` (recorded actions open-loop) and
any policy (eval.rollout). Recording (sim.collect) and evaluation use the same loop, so an
expert episode ends the same way everywhere.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from omega0.sim.controller import LATENT_SOURCES, frames_from_targets
from omega0.sim.experts import make_expert
from omega0.sim.types import WholeBodyTarget

SETTLE_STEPS = 30  # steps run on after the expert's script ends (a released object falls, a door swings)


@dataclass(frozen=True)
class EpisodeRun:
    """How an episode ended: the latched stage marks and the number of steps taken."""

    stages: list[int]
    steps: int

    @property
    def success(self) -> bool:
        return bool(self.stages) and all(self.stages)


def run_episode(
    env,
    seed: int,
    act: Callable[[dict], np.ndarray | WholeBodyTarget | None],
    limit: int | None = None,
    *,
    observe: Callable[[dict], None] | None = None,
    after_step: Callable[[dict], None] | None = None,
) -> EpisodeRun:
    """Reset `env` to `seed` and step it with `act(obs)` (see the module docstring) for at most
    `limit` steps (default: the env's time limit)."""
    obs = env.reset(seed=seed)
    info = env.info()
    steps = 0
    for _ in range(env.max_steps if limit is None else limit):
        if observe is not None:
            observe(obs)
        action = act(obs)
        if action is None:
            break
        if isinstance(action, WholeBodyTarget):
            obs, _, terminated, truncated, info = env.step_target(action)
        else:
            obs, _, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
        steps += 1
        if after_step is not None:
            after_step(obs)
        if terminated or truncated:
            break
    if observe is not None:
        observe(obs)
    return EpisodeRun([int(v) for v in info["stages"]], steps)


def replay(env, seed: int, actions: Iterable, limit: int | None = None, *,
           observe: Callable[[dict], None] | None = None) -> EpisodeRun:
    """Open-loop: reset to `seed` and drive the env by the recorded [latent, hand] `actions` alone."""
    actions = list(actions)
    it = iter(actions)
    limit = len(actions) if limit is None else min(limit, len(actions))
    return run_episode(env, seed, lambda obs: next(it, None), limit, observe=observe)


# --------------------------------------------------------------------------- the expert
def make_task_expert(env, seed: int, stance_jitter: float = 0.0, takeover: bool = False):
    """The task's expert on the env's world; `takeover`: built mid-episode, it re-plans from the world's state."""
    # seed + 1: the same expert randomness as omega0.sim.experts.validate (raw tracking).
    return make_expert(env.task.name, env.world, env.layout, np.random.default_rng(seed + 1),
                       stance_jitter=stance_jitter, takeover=takeover)


class ExpertEnd:
    """Ends an expert episode: a failed script at once, a finished one after SETTLE_STEPS."""

    def __init__(self) -> None:
        self.after_done = 0

    def over(self, expert) -> bool:
        if not getattr(expert, "done", False):
            return False
        if getattr(expert, "failure", None) is not None:
            return True
        self.after_done += 1
        return self.after_done > SETTLE_STEPS


def reference_window(expert, world) -> tuple[np.ndarray, np.ndarray]:
    """The expert's next W reference frames as (W, 33) and the first frame's hand command (2,)."""
    refs = expert.reference(world)
    return frames_from_targets(refs), np.asarray(refs[0].hand, dtype=np.float32)


@dataclass(frozen=True)
class ExpertAction:
    """One step of the expert: its reference window, the proprio it was encoded with, the latent."""

    window: np.ndarray  # (W, 33) reference frames
    hand: np.ndarray  # (2,) hand command of the first frame
    proprio: np.ndarray  # (33,) the world's proprio at encoding time
    latent: np.ndarray | None  # (64,) codec.encode(window, proprio); None without a codec

    @property
    def action(self) -> np.ndarray:
        """[latent 64, hand 2], the recorded action."""
        if self.latent is None:
            raise ValueError("ExpertAction.action: no latent (the expert ran without a codec)")
        return np.concatenate([self.latent, self.hand]).astype(np.float32)

    @property
    def target(self) -> WholeBodyTarget:
        """The first reference frame with its hand command: what the world tracks without the codec."""
        return WholeBodyTarget.from_vector(np.concatenate([self.window[0], self.hand]))


def expert_action(expert, world, codec=None, latent_source: str | None = None) -> ExpertAction:
    """The expert's next reference window and its latent by `codec` with the world's proprio: the encoder's
    (latent_source "encode") or the decoder's inversion ("invert"); None: the expert's own `latent_source`."""
    source = latent_source or getattr(expert, "latent_source", "encode")
    if source not in LATENT_SOURCES:
        raise ValueError(f"latent_source must be one of {LATENT_SOURCES}, got {source!r}")
    window, hand = reference_window(expert, world)
    proprio = np.asarray(world.proprio(), dtype=np.float32)
    latent = None
    if codec is not None:
        latent = codec.encode_numpy(window, proprio) if source == "encode" else codec.invert_numpy(window, proprio)
    return ExpertAction(window, hand, proprio, latent)


class ExpertDriver:
    """The task expert as an `act(obs)` for `run_episode`.

    Built on the first call (after the reset, on that layout). Each step it returns the
    expert's latent action for the env's latent controller, or with `raw=True` the reference
    frame itself (the world tracks it, no codec; `codec` may then be None). With
    `action_noise` > 0 the executed latent gets N(0, action_noise²) per dim (seeded by `seed`);
    `decided` keeps the clean ExpertActions. Returns None once `ExpertEnd` says the episode is over.
    `stance_jitter` (m) varies where the expert stands to grasp (ScriptedExpert.jittered).
    `latent_source` overrides the expert's own (`expert_action`).
    `takeover`: the driver's first call is mid-episode (another driver ran the env until now): the
    expert is built from that state and re-plans from it (DAgger, omega0.eval.dagger).
    """

    def __init__(self, env, seed: int, codec=None, *, raw: bool = False, action_noise: float = 0.0,
                 stance_jitter: float = 0.0, latent_source: str | None = None, takeover: bool = False) -> None:
        if codec is None and not raw:
            raise ValueError("ExpertDriver: a codec is needed unless raw=True")
        self.env, self.seed, self.codec, self.raw, self.action_noise = env, seed, codec, raw, action_noise
        self.stance_jitter, self.latent_source, self.takeover = stance_jitter, latent_source, takeover
        self.expert = None
        self.end = ExpertEnd()
        self.decided: list[ExpertAction] = []
        self._noise_rng = np.random.default_rng([seed, 7])

    def __call__(self, obs) -> np.ndarray | WholeBodyTarget | None:
        if self.expert is None:
            self.expert = make_task_expert(self.env, self.seed, self.stance_jitter, self.takeover)
        elif self.end.over(self.expert):
            return None
        step = expert_action(self.expert, self.env.world, self.codec, self.latent_source)
        self.decided.append(step)
        if self.raw:
            return step.target
        executed = step.action
        if self.action_noise > 0:
            n = len(step.latent)
            executed[:n] = np.clip(step.latent + self.action_noise * self._noise_rng.standard_normal(n), -1, 1)
        return executed

    @property
    def failure(self) -> str | None:
        """Why the expert's script gave up, if it did."""
        return getattr(self.expert, "failure", None)

    def actions(self) -> np.ndarray:
        """(T, 66) the clean [latent, hand] actions decided so far."""
        return np.asarray([s.action for s in self.decided], dtype=np.float32).reshape(-1, 66)


__all__ = ["EpisodeRun", "ExpertAction", "ExpertDriver", "ExpertEnd", "SETTLE_STEPS", "expert_action",
           "make_task_expert", "reference_window", "replay", "run_episode"]
