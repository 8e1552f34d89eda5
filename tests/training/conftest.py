"""Shared fixtures: a small synthetic ω-HOME dataset and its tiny-policy feature caches."""

from __future__ import annotations

import pytest

from omega0.data.keys import IMAGE_EGO, IMAGE_EXO

VIEWS = (IMAGE_EGO, IMAGE_EXO)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    from omega0.data.synth import write_synthetic

    root = tmp_path_factory.mktemp("data") / "ds"
    return write_synthetic(root, episodes=3, frames=14, image_size=(32, 32), views=VIEWS, seed=0)


@pytest.fixture(scope="session")
def tiny_cached(tiny_dataset):
    """tiny_dataset with every cache the `tiny` Stage-2/3 policy reads (built in-process)."""
    from omega0.data import NormStats
    from omega0.training.cache import ENCODERS, FINGERPRINT_NAME, build_cache, policy_cache_spec
    from omega0.training.config import get_train_config
    from omega0.training.recipes import build_policy

    policy = build_policy(get_train_config("tiny", "stage2"), NormStats.from_dataset(tiny_dataset))
    fps = policy.encoder_fingerprints()
    for enc in ENCODERS:
        if FINGERPRINT_NAME[enc] in fps:
            build_cache(tiny_dataset, policy_cache_spec(policy, enc, VIEWS), batch_size=8, progress=False)
    return tiny_dataset
