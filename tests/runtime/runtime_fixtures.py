"""Helpers shared by the runtime tests (imported by name: tests/conftest.py puts tests/runtime on sys.path)."""

from __future__ import annotations

import time

import numpy as np

from omega0.embodiment import get_embodiment


class ToyController:
    """A controller whose state is the last latent (as the sim controller's, structurally)."""

    fps = 30.0
    embodiment = "g1_dex3"

    def __init__(self):
        self.steps = 0

    def reset(self, initial_state=None):
        self.steps = 0
        return np.zeros(get_embodiment(self.embodiment).state_dim, np.float32)

    def step(self, latent, hand):
        self.steps += 1
        state = np.zeros(get_embodiment(self.embodiment).state_dim, np.float32)
        state[0] = self.steps
        return state


class FakeClock:
    """Time that passes only when a test (or a fake sleep) says so: `clock()` reads it, `advance(dt)` and
    `sleep(dt)` move it on. `sleep` also yields the real CPU for a moment, so a thread waiting for this
    time to pass (a stand-in inference) sees it before the caller goes on."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = float(t)

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += float(dt)

    def sleep(self, dt: float) -> None:
        self.advance(dt)
        time.sleep(0.001)

    def wait_until(self, t: float, real_timeout_s: float = 10.0) -> bool:
        """Block (really) until this clock reads `t` or later; False if it did not within the real timeout."""
        give_up = time.monotonic() + real_timeout_s
        while self.t < t:
            if time.monotonic() > give_up:
                return False
            time.sleep(0.0002)
        return True
