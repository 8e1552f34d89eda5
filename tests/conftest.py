import os

import numpy as np
import pytest
import torch

# Tests run on one thread: timings on 2 shared cores are noisy, and determinism matters more.
torch.set_num_threads(1)
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
