"""Stand-in policies and norm stats for runtime tests (no model needed)."""

from __future__ import annotations

import hashlib
import json
import threading
import time

import numpy as np
import pytest
import torch

from omega0.data.keys import IMAGE_EGO, STATE
from omega0.embodiment import ACTION_DIM, LATENT_DIM, get_embodiment

EMBODIMENT = "g1_dex3"
STATE_DIM = get_embodiment(EMBODIMENT).state_dim


class FakeNormStats:
    """A NormStats look-alike with round numbers: latent mean 1 / std 2, hands min 0 / max 1,
    so that a missing or doubled denormalization shows exactly; the state is left as it is.
    Server tests use the real one."""

    def __init__(self, mean=1.0, std=2.0, hand_min=0.0, hand_max=1.0, embodiment=EMBODIMENT):
        self.mean = np.full(LATENT_DIM, mean, np.float32)
        self.std = np.full(LATENT_DIM, std, np.float32)
        self.hand_min = np.full(2, hand_min, np.float32)
        self.hand_max = np.full(2, hand_max, np.float32)
        self.embodiment = embodiment

    def normalize_state(self, x):
        """The identity, so that the executor's state normalization leaves ScriptedPolicy's step
        counter (state[..., 0]) as it is."""
        return x

    def unnormalize_action(self, x):
        x = np.asarray(x, np.float32)
        out = x.copy()
        out[..., :LATENT_DIM] = x[..., :LATENT_DIM] * self.std + self.mean
        out[..., LATENT_DIM:] = x[..., LATENT_DIM:] * (self.hand_max - self.hand_min) + self.hand_min
        return out

    def normalize_action(self, x):
        x = np.asarray(x, np.float32)
        out = x.copy()
        out[..., :LATENT_DIM] = (x[..., :LATENT_DIM] - self.mean) / self.std
        out[..., LATENT_DIM:] = (x[..., LATENT_DIM:] - self.hand_min) / (self.hand_max - self.hand_min)
        return out

    def to_dict(self):
        return {"mean": self.mean.tolist(), "std": self.std.tolist(), "hand_min": self.hand_min.tolist(),
                "hand_max": self.hand_max.tolist(), "embodiment": self.embodiment}

    @classmethod
    def from_dict(cls, d):
        s = cls(embodiment=d["embodiment"])
        s.mean, s.std = np.asarray(d["mean"], np.float32), np.asarray(d["std"], np.float32)
        s.hand_min, s.hand_max = np.asarray(d["hand_min"], np.float32), np.asarray(d["hand_max"], np.float32)
        return s

    def fingerprint(self):
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


class ScriptedPolicy:
    """A chunk policy whose output encodes time, so tests can check alignment.

    The observation's state carries the control step t0 (state[..., 0]; the executor passes it
    through FakeNormStats' identity normalize_state). Row j of the
    chunk is, in normalized latent units, ramp*(t0 + j) + offset*call (+ noise_scale*noise);
    hands are 0.5. With `honor_prefix` the clean prefix is reproduced exactly (as an
    RTC-trained policy's contract says); without it the executor must still keep it.
    """

    def __init__(self, horizon=25, ramp=0.01, offset=0.0, noise_scale=0.0, honor_prefix=True,
                 delays=None, norm_stats=None, clock=None, waited=()):
        self.horizon, self.ramp, self.offset, self.noise_scale = horizon, ramp, offset, noise_scale
        self.honor_prefix = honor_prefix
        self.delays = dict(delays or {})  # call index -> seconds the inference takes
        # With a FakeClock those seconds are its time: the calls in `waited` are those the robot waits for
        # (their time passes at once); any other runs while the robot steps, and returns once the robot's
        # steps have moved the clock on by its seconds. Without one they are slept for real.
        self.clock, self.waited = clock, set(waited)
        self.gates: dict[int, threading.Event] = {}  # call index -> wait for this event
        self.norm_stats = norm_stats or FakeNormStats()
        self.calls = 0
        self.log: list[dict] = []
        self.finished = threading.Event()
        self.poison: dict[int, tuple[int, float]] = {}  # call -> (row, value) written into the chunk

    def chunk_value(self, t: float, call: int) -> float:
        return self.ramp * t + self.offset * call

    def sample_actions(self, observation, prefix=None, noise=None, steps=None):
        start = None if self.clock is None else self.clock()
        call = self.calls
        self.calls += 1
        self.finished.clear()
        state = observation[STATE]
        t0 = float(state[0, 0])
        B = state.shape[0]
        j = torch.arange(self.horizon, dtype=torch.float32)
        out = torch.full((B, self.horizon, ACTION_DIM), 0.5)
        out[..., :LATENT_DIM] = (self.ramp * (t0 + j) + self.offset * call)[None, :, None]
        if noise is not None and self.noise_scale:
            out = out + self.noise_scale * torch.as_tensor(noise)
        if call in self.poison:
            row, value = self.poison[call]
            out[:, row, 0] = value
        if prefix is not None and self.honor_prefix:
            out[:, : prefix.shape[1]] = torch.as_tensor(prefix)
        self.log.append({"t0": t0, "prefix": None if prefix is None else np.asarray(torch.as_tensor(prefix)).copy(),
                         "noise": None if noise is None else np.asarray(torch.as_tensor(noise)).copy(), "steps": steps})
        if call in self.gates:
            self.gates[call].wait(10)
        if call in self.delays:
            self._take(self.delays[call], call, start)
        self.finished.set()
        return out

    def _take(self, seconds: float, call: int, start: float | None) -> None:
        if self.clock is None:
            time.sleep(seconds)
        elif call in self.waited:
            self.clock.advance(seconds)
        else:
            assert self.clock.wait_until(start + seconds), f"inference {call}: the clock never moved on {seconds} s"

    def reset(self):
        pass


def observation(t: int, image_hw=(8, 8)) -> dict:
    return {STATE: np.full(STATE_DIM, float(t), np.float32),
            IMAGE_EGO: np.zeros((*image_hw, 3), np.uint8), "task": "test task"}


@pytest.fixture
def norm_stats():
    return FakeNormStats()


def make_real_norm_stats(embodiment=EMBODIMENT, seed=0):
    from omega0.data.normalize import NormStats

    rng = np.random.default_rng(seed)
    state = rng.normal(size=(200, get_embodiment(embodiment).state_dim))
    action = rng.normal(0.5, 2.0, size=(200, ACTION_DIM))
    action[:, LATENT_DIM:] = rng.uniform(0, 1, size=(200, 2))
    return NormStats.from_arrays(state, action, embodiment)


@pytest.fixture
def real_norm_stats():
    return make_real_norm_stats()
