"""A `sim` Stage-3 run on a small dataset: validation action MSE (of sampled chunks) falls."""

from __future__ import annotations

import numpy as np
import pytest

from omega0.data.keys import ACTION, IMAGE_EGO


def _learnable_dataset(root, episodes: int = 6, frames: int = 30):
    """Synthetic episodes (omega0.data.synth) whose actions follow the instruction.

    synth's own actions are independent random curves, which no policy can predict; here each
    of two instructions has its own action level (plus a small smooth wobble), so that held-out
    episodes of the same instructions are predictable and a falling validation MSE means learning.
    """
    from omega0.data import DatasetWriter
    from omega0.data.synth import synth_episode

    rng = np.random.default_rng(0)
    levels = np.random.default_rng(1).normal(0, 1.5, size=(2, 66))
    levels[:, 64:] = [[0.1, 0.9], [0.8, 0.2]]  # hand commands in [0, 1]
    with DatasetWriter.create(root, embodiment="g1_dex3", views=(IMAGE_EGO,), image_size=(96, 96), has_smpl=False) as w:
        for i in range(episodes):
            ep = synth_episode(rng, "g1_dex3", frames, (96, 96), (IMAGE_EGO,), False, 30, task_id=i % 2)
            wobble = 0.1 * np.sin(np.linspace(0, 3, frames))[:, None] * rng.normal(size=(1, 66))
            act = levels[i % 2][None] + wobble
            act[:, 64:] = np.clip(act[:, 64:], 0, 1)
            ep[ACTION] = act.astype(np.float32)
            w.add_episode(ep)
    return root


@pytest.mark.slow
def test_sim_stage3_validation_action_mse_falls(tmp_path):
    from omega0.data import NormStats
    from omega0.training.cache import ENCODERS, FINGERPRINT_NAME, build_cache, policy_cache_spec
    from omega0.training.config import resolve_config
    from omega0.training.recipes import build_policy, make_recipe
    from omega0.training.trainer import Trainer

    root = _learnable_dataset(tmp_path / "ds")
    cfg = resolve_config("sim", "stage3", [f"datasets={root}", "batch_size=8", "steps=40", "val_every=10",
                                           "val_batches=2", "lr=1e-3", "warmup_steps=2", "save_every=0",
                                           "num_workers=0", "tensorboard=false", "ema_decay=0.9", "val_episodes=2",
                                           "val_at_start=true"])
    policy = build_policy(cfg, NormStats.from_dataset(root))
    fps = policy.encoder_fingerprints()
    for enc in ENCODERS:
        if FINGERPRINT_NAME[enc] in fps:
            build_cache(root, policy_cache_spec(policy, enc, (IMAGE_EGO,)), batch_size=16, progress=False)
    del policy
    res = Trainer(cfg, make_recipe(cfg), tmp_path / "run").fit()
    mse = [v["action_mse"] for v in res.val_history]
    assert [v["step"] for v in res.val_history] == [0, 10, 20, 30, 40]
    print("validation action MSE:", mse)
    assert mse[-1] < 0.5 * mse[0], mse  # step 40 against the initial weights
