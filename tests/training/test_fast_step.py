"""The fast training step (fast_step=true, the default) learns what the reference step learns:
a fixed-seed Stage-3 run gives the same losses and weights to float tolerance."""

from __future__ import annotations

import pytest
import torch

from omega0.data.keys import IMAGE_EGO


@pytest.fixture(scope="module")
def sim_cached(tmp_path_factory):
    """A small `sim` dataset (ego view) with its Stage-3 caches."""
    from omega0.data import NormStats
    from omega0.data.synth import write_synthetic
    from omega0.training.cache import ENCODERS, FINGERPRINT_NAME, build_cache, policy_cache_spec
    from omega0.training.config import resolve_config
    from omega0.training.recipes import build_policy

    root = write_synthetic(tmp_path_factory.mktemp("sim") / "ds", episodes=2, frames=16, image_size=(96, 96),
                           views=(IMAGE_EGO,), seed=0)
    policy = build_policy(resolve_config("sim", "stage3", [f"datasets={root}"]), NormStats.from_dataset(root))
    fps = policy.encoder_fingerprints()
    for enc in ENCODERS:
        if FINGERPRINT_NAME[enc] in fps:
            build_cache(root, policy_cache_spec(policy, enc, (IMAGE_EGO,)), batch_size=16, progress=False)
    return root


def _run(root, out, fast: bool, extra=()):
    from omega0.training.config import resolve_config
    from omega0.training.recipes import make_recipe
    from omega0.training.trainer import Trainer

    torch.set_num_threads(1)
    cfg = resolve_config("sim", "stage3", [f"datasets={root}", "batch_size=4", "steps=4", "val_episodes=0",
                                           "warmup_steps=1", "lr=1e-3", "tensorboard=false", "save_every=0",
                                           f"fast_step={str(fast).lower()}", *extra])
    trainer = Trainer(cfg, make_recipe(cfg), out)
    res = trainer.fit()
    from omega0.training.checkpoint import load_tensors

    return res.losses, load_tensors(res.checkpoint / "train_model.safetensors")


@pytest.mark.slow
def test_fast_step_losses_equal_the_reference(sim_cached, tmp_path):
    ref_losses, ref_w = _run(sim_cached, tmp_path / "ref", fast=False)
    fast_losses, fast_w = _run(sim_cached, tmp_path / "fast", fast=True)
    assert len(ref_losses) == len(fast_losses) == 4
    torch.testing.assert_close(torch.tensor(fast_losses), torch.tensor(ref_losses), rtol=1e-4, atol=1e-5)
    assert set(fast_w) == set(ref_w)
    for n in ref_w:
        torch.testing.assert_close(fast_w[n], ref_w[n], rtol=1e-3, atol=1e-5, msg=n)


@pytest.mark.slow
def test_fast_step_switches_the_paths(sim_cached, tmp_path):
    from omega0.training.config import resolve_config
    from omega0.training.recipes import make_recipe
    from omega0.training.trainer import Trainer

    for fast in (True, False):
        cfg = resolve_config("sim", "stage3", [f"datasets={sim_cached}", "batch_size=2", "val_episodes=0",
                                               "tensorboard=false", f"fast_step={str(fast).lower()}"])
        trainer = Trainer(cfg, make_recipe(cfg), tmp_path / str(fast))
        trainer._setup(None)
        assert trainer.model.predictor.shared_queries is fast
        assert trainer.model.predictor.rope.fused_rotation is fast and trainer.model.fusion.rope.fused_rotation is fast
        assert all(blk.attn.math_attention is fast and blk.cross.math_attention is fast
                   for blk in trainer.model.dit.blocks)
        assert all(bool(g["fused"]) is fast for g in trainer.optimizer.param_groups)
        trainer.close()


@pytest.mark.slow
def test_compiled_step_losses_equal_the_reference(sim_cached, tmp_path):
    """compile=true (torch.compile of the predictor, fusion and DiT for the step; ~1 min here)."""
    ref_losses, ref_w = _run(sim_cached, tmp_path / "ref", fast=False)
    comp_losses, comp_w = _run(sim_cached, tmp_path / "compiled", fast=True, extra=("compile=true",))
    torch.testing.assert_close(torch.tensor(comp_losses), torch.tensor(ref_losses), rtol=1e-4, atol=1e-5)
    for n in ref_w:
        torch.testing.assert_close(comp_w[n], ref_w[n], rtol=1e-3, atol=1e-5, msg=n)
