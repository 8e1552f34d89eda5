"""Offline diagnostics (`omega0 eval offline`, omega0.models.diagnostics) on the tiny policy."""

from __future__ import annotations

import json
import math

import pytest
import torch
from torch import nn

from omega0.data.keys import ACTION, IMAGE_EGO, IMAGE_EXO

torch.set_num_threads(1)

VIEWS = (IMAGE_EGO, IMAGE_EXO)
METRICS = ("x0_high_noise", "sampled_chunk", "mean_of_samples", "baseline_mean", "baseline_hold_last")
TIMESTEPS = ("0", "100", "300", "500", "700", "900", "999")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from omega0.data.synth import write_synthetic

    root = tmp_path_factory.mktemp("offline") / "ds"
    return write_synthetic(root, episodes=3, frames=14, image_size=(32, 32), views=VIEWS, seed=0)


@pytest.fixture(scope="module")
def checkpoint(dataset, tmp_path_factory):
    """A tiny Stage-2 policy whose DiT output is not zero (a fresh one predicts exactly the mean)."""
    from omega0.data import NormStats
    from omega0.training.config import get_train_config
    from omega0.training.recipes import build_policy

    policy = build_policy(get_train_config("tiny", "stage2"), NormStats.from_dataset(dataset))
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in policy.dit.parameters():
            p.add_(0.2 * torch.randn(p.shape, generator=g))
    d = tmp_path_factory.mktemp("ckpt") / "policy"
    policy.save_pretrained(d)
    return d


@pytest.fixture(scope="module")
def cached_dataset(dataset, checkpoint):
    """`dataset` with the checkpoint's feature caches built (the raw path stays usable with --no-cache)."""
    from omega0.models import Omega0Policy
    from omega0.training.cache import ENCODERS, FINGERPRINT_NAME, build_cache, policy_cache_spec

    policy = Omega0Policy.from_pretrained(checkpoint)
    fps = policy.encoder_fingerprints()
    for enc in ENCODERS:
        if FINGERPRINT_NAME[enc] in fps:
            build_cache(dataset, policy_cache_spec(policy, enc, VIEWS), batch_size=8, progress=False)
    return dataset


def _run(capsys, *argv) -> dict:
    from omega0.cli import main

    assert main(["eval", "offline", *map(str, argv), "--json"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _args(ckpt, ds, *extra):
    return ("--checkpoint", ckpt, "--dataset", ds, "--batches", "1", "--batch-size", "8", "--samples", "2", *extra)


@pytest.mark.slow
def test_cli_reports_every_number_for_train_and_held_out(capsys, checkpoint, cached_dataset):
    raw = _run(capsys, *_args(checkpoint, cached_dataset, "--no-cache"))
    assert raw["features"] == "raw" and raw["val_episodes"] == 1
    assert set(raw["groups"]) == {"train", "held_out"}
    assert raw["groups"]["train"]["episodes"] == [0, 1] and raw["groups"]["held_out"]["episodes"] == [2]
    for g in raw["groups"].values():
        assert 0 < g["frames"] <= 8 * 25
        assert tuple(g["x0_by_timestep"]) == TIMESTEPS
        for errs in [*g["x0_by_timestep"].values(), *(g[m] for m in METRICS)]:
            assert set(errs) == {"latent", "hand"} and all(math.isfinite(v) and v >= 0 for v in errs.values())
        curve = [g["x0_by_timestep"][t]["latent"] for t in TIMESTEPS]
        assert len(set(curve)) > 1  # the error depends on the noise level
    # the cached features are the encoders' own: the same numbers. One episode (one instruction)
    # per group: the VLM stand-in's features of a raw batch depend on the other rows' instructions.
    raw = _run(capsys, *_args(checkpoint, cached_dataset, "--no-cache", "--episodes", "0,2"))
    cached = _run(capsys, *_args(checkpoint, cached_dataset, "--episodes", "0,2"))
    assert cached["features"] == "cache"
    for name, g in raw["groups"].items():
        for m in METRICS:
            for d in ("latent", "hand"):
                assert cached["groups"][name][m][d] == pytest.approx(g[m][d], rel=1e-4, abs=1e-6)
    # and the table
    from omega0.cli import main

    assert main(["eval", "offline", *map(str, _args(checkpoint, cached_dataset))]) == 0
    table = capsys.readouterr().out
    assert "held-out latent" in table and "x0 at t=999" in table and "baseline: hold a_t" in table


def test_episodes_and_val_episodes_pick_the_groups(capsys, checkpoint, dataset):
    r = _run(capsys, *_args(checkpoint, dataset, "--episodes", "0,2", "--samples", "0"))
    assert {k: v["episodes"] for k, v in r["groups"].items()} == {"train": [0], "held_out": [2]}
    assert "sampled_chunk" not in r["groups"]["train"] and "x0_high_noise" in r["groups"]["train"]
    r = _run(capsys, *_args(checkpoint, dataset, "--val-episodes", "2", "--samples", "0"))
    assert {k: v["episodes"] for k, v in r["groups"].items()} == {"train": [0], "held_out": [1, 2]}
    from omega0.cli import main

    assert main(["eval", "offline", *map(str, _args(checkpoint, dataset, "--episodes", "7"))]) == 2
    assert "not in the dataset" in capsys.readouterr().err


def test_val_episodes_come_from_the_checkpoint(tmp_path):
    from omega0.eval.offline import checkpoint_val_episodes

    assert checkpoint_val_episodes(tmp_path) == 1
    (tmp_path / "trainer_state.json").write_text(json.dumps({"train_config": {"val_episodes": 3}}))
    assert checkpoint_val_episodes(tmp_path) == 3


@pytest.mark.slow
def test_same_seed_same_numbers_other_seed_other_numbers(capsys, checkpoint, dataset):
    a = _run(capsys, *_args(checkpoint, dataset, "--seed", "3"))
    b = _run(capsys, *_args(checkpoint, dataset, "--seed", "3"))
    c = _run(capsys, *_args(checkpoint, dataset, "--seed", "4"))
    assert a == b
    assert a["groups"]["train"]["x0_high_noise"] != c["groups"]["train"]["x0_high_noise"]


class OracleDiT(nn.Module):
    """Returns the true x0 (plus `offset`) whatever its input: a DiT that knows the answer."""

    def __init__(self, horizon: int, offset: torch.Tensor) -> None:
        super().__init__()
        self.inp = nn.Linear(1, 1)  # policy.device reads dit.inp.weight
        self.horizon, self.offset, self.target = horizon, offset, None

    def prepare(self, cond, cond_mask, pooled, timesteps=None) -> dict:
        return {}

    def forward(self, z, t, clean, cond=None, cond_mask=None, pooled=None, prepared=None):
        assert not clean.any()  # no RTC prefix
        return self.target.to(z) + self.offset


def _policy_and_batch(checkpoint, dataset):
    """The checkpoint and one batch holding every frame of every episode (chunks run into padding)."""
    from omega0.eval.offline import group_batches, group_dataset
    from omega0.models import Omega0Policy

    policy = Omega0Policy.from_pretrained(checkpoint).eval()
    batch = next(iter(group_batches(group_dataset(policy, dataset, [0, 1, 2], None), 0, 4096, seed=0)))
    assert batch["action_is_pad"].any() and not batch["action_is_pad"].all()
    return policy, batch


@pytest.mark.parametrize("latent_offset", [0.0, 0.5])
def test_an_oracle_dit_scores_its_offset_and_the_baselines_are_exact(checkpoint, dataset, latent_offset):
    from omega0.models import diagnostics as dg

    policy, batch = _policy_and_batch(checkpoint, dataset)
    offset = torch.zeros(66)
    offset[:64] = latent_offset
    policy.dit = OracleDiT(policy.config.horizon, offset)
    policy.dit.target = batch[ACTION].float()
    expected = {"latent": latent_offset**2, "hand": 0.0}
    g = torch.Generator().manual_seed(0)
    for errs in dg.x0_errors(policy, batch, generator=g).values():
        assert errs == pytest.approx(expected, abs=1e-9)
    assert dg.x0_error_high_noise(policy, batch, generator=g) == pytest.approx(expected, abs=1e-9)
    if latent_offset == 0.0:  # DDIM with an exact denoiser returns x0 exactly
        assert dg.sampled_chunk_mse(policy, batch, samples=2, generator=g) == pytest.approx(expected, abs=1e-9)
        assert dg.mean_of_samples_mse(policy, batch, samples=2, generator=g) == pytest.approx(expected, abs=1e-9)

    z0, valid = batch[ACTION].float(), ~batch["action_is_pad"]
    zv = z0[valid]  # (valid frames, 66)
    assert dg.mean_baseline(policy, batch)["latent"] == pytest.approx(float((zv[:, :64] ** 2).mean()), rel=1e-6)
    hand_mean = policy.norm_stats.normalize_action(policy.norm_stats.action.mean)[64:]
    want_hand = float(((zv[:, 64:] - torch.as_tensor(hand_mean).float()) ** 2).mean())
    assert dg.mean_baseline(policy, batch)["hand"] == pytest.approx(want_hand, rel=1e-6)
    hold = ((z0 - z0[:, :1]) ** 2)[valid]
    assert dg.hold_last_baseline(batch) == pytest.approx(
        {"latent": float(hold[:, :64].mean()), "hand": float(hold[:, 64:].mean())}, rel=1e-6)


@pytest.mark.slow
def test_the_mean_of_samples_is_no_worse_than_one_sample_and_evaluate_pools_frames(checkpoint, dataset):
    """By convexity the MSE of the samples' mean is at most their mean MSE, strictly when they differ."""
    from omega0.models import diagnostics as dg

    policy, batch = _policy_and_batch(checkpoint, dataset)
    g = torch.Generator().manual_seed(0)
    chunks = dg.sample_chunks(policy, batch, 8, generator=g)
    assert chunks.shape == (8, *batch[ACTION].shape)
    one = dg.sampled_chunk_mse(policy, batch, chunks=chunks)
    mean = dg.mean_of_samples_mse(policy, batch, chunks=chunks)
    assert mean["latent"] < one["latent"]
    r = dg.evaluate(policy, [batch], seed=0, samples=2)
    assert r == dg.evaluate(policy, [batch], seed=0, samples=2)
    assert r["frames"] == int((~batch["action_is_pad"]).sum())


@pytest.mark.slow
def test_samples_follow_the_checkpoints_temperature(capsys, checkpoint, dataset, tmp_path):
    import shutil

    r = _run(capsys, *_args(checkpoint, dataset, "--episodes", "0"))
    assert r["noise_scale"] == 1.0
    g = r["groups"]["train"]
    assert g["mean_of_samples"]["latent"] < g["sampled_chunk"]["latent"]  # two different samples averaged
    cold = tmp_path / "cold"
    shutil.copytree(checkpoint, cold)
    meta = json.loads((cold / "config.json").read_text())
    meta["config"]["diffusion"]["sample_noise_scale"] = 0.0
    (cold / "config.json").write_text(json.dumps(meta))
    r = _run(capsys, *_args(cold, dataset, "--episodes", "0"))
    g = r["groups"]["train"]
    assert r["noise_scale"] == 0.0 and g["mean_of_samples"] == pytest.approx(g["sampled_chunk"])  # deterministic
    assert _run(capsys, *_args(cold, dataset, "--episodes", "0", "--noise-scale", "1")) == {
        **_run(capsys, *_args(checkpoint, dataset, "--episodes", "0")), "checkpoint": str(cold)}
    from omega0.cli import main

    assert main(["eval", "offline", *map(str, _args(cold, dataset, "--noise-scale", "2"))]) == 2
    assert "--noise-scale must be in [0, 1]" in capsys.readouterr().err
