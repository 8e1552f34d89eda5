"""Tiny datasets shared by the data tests (built once per session, copied before corrupting)."""

import shutil

import numpy as np
import pytest

from omega0.data import DatasetWriter
from omega0.data.synth import synth_episode

SIZE = (32, 32)
LENGTHS = (20, 24, 16)


@pytest.fixture(scope="session")
def tiny_episodes():
    rng = np.random.default_rng(123)
    return [synth_episode(rng, "g1_dex3", T, SIZE, task_id=i) for i, T in enumerate(LENGTHS)]


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory, tiny_episodes):
    root = tmp_path_factory.mktemp("tiny") / "ds"
    with DatasetWriter.create(root, embodiment="g1_dex3", image_size=SIZE) as w:
        for ep in tiny_episodes:
            w.add_episode(ep)
    return root


@pytest.fixture
def tiny_copy(tiny_dataset, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(tiny_dataset, dst)
    return dst
