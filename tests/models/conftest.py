"""Fixtures for the model tests."""

from __future__ import annotations

import numpy as np
import pytest

from omega0.data.normalize import NormStats

from model_fixtures import EMB


@pytest.fixture(scope="session")
def norm_stats() -> NormStats:
    rng = np.random.default_rng(0)
    state = rng.normal(size=(200, EMB.state_dim)).astype(np.float32)
    action = rng.normal(size=(200, EMB.action_dim)).astype(np.float32)
    action[:, 64:] = rng.uniform(0, 1, size=(200, 2))
    return NormStats.from_arrays(state, action, "g1_dex3")
