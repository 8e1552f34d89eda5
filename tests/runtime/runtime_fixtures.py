"""Helpers shared by the runtime tests (imported by name: tests/conftest.py puts tests/runtime on sys.path)."""

from __future__ import annotations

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
