"""ACT and Diffusion Policy: shapes, determinism, save/load, learning on a toy batch, clear errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from omega0.data.keys import ACTION, IMAGE_EGO, IMAGE_EXO, STATE, TASK
from omega0.data.normalize import NormStats
from omega0.models import CheckpointError, Omega0Policy
from omega0.models.baselines import (
    ACTPolicy,
    DiffusionPolicy,
    get_baseline_config,
    load_baseline,
    make_baseline,
)

from model_fixtures import EMB

KINDS = ("act", "dp")


def _policy(kind, norm_stats, seed=0, **overrides):
    torch.manual_seed(seed)
    return make_baseline(kind, get_baseline_config(kind, "tiny", **overrides), norm_stats)


def _batch(B=3, size=32, H=25, seed=0):
    g = torch.Generator().manual_seed(seed)
    pad = torch.zeros(B, H, dtype=torch.bool)
    pad[0, -5:] = True
    return {IMAGE_EGO: torch.randint(0, 256, (B, size, size, 3), dtype=torch.uint8, generator=g),
            STATE: torch.randn(B, EMB.state_dim, generator=g), ACTION: torch.randn(B, H, EMB.action_dim, generator=g),
            "action_is_pad": pad, TASK: ["wipe the table"] * B}


def _obs(B=2, size=32, seed=1):
    b = _batch(B, size, seed=seed)
    return {k: v for k, v in b.items() if k not in (ACTION, "action_is_pad")}


@pytest.mark.parametrize("kind", KINDS)
def test_shapes_and_loss_terms(kind, norm_stats):
    policy = _policy(kind, norm_stats)
    loss, metrics = policy.compute_loss(_batch())
    assert loss.dim() == 0 and torch.isfinite(loss)
    assert metrics["loss"] == pytest.approx(loss.item())
    assert ({"loss_l1", "loss_kl"} if kind == "act" else {"loss_diffusion"}) <= set(metrics)
    loss.backward()
    assert all(p.grad is not None for n, p in policy.named_parameters()), "a parameter gets no gradient"
    policy.eval()
    assert policy.sample_actions(_obs(B=2)).shape == (2, 25, EMB.action_dim)
    # an unbatched observation (as the runtime sends it), at another image size (resized)
    one = {IMAGE_EGO: np.zeros((48, 48, 3), np.uint8), STATE: np.zeros(EMB.state_dim, np.float32), TASK: "x"}
    assert policy.sample_actions(one).shape == (1, 25, EMB.action_dim)
    assert policy.image_keys("mop the floor") == (IMAGE_EGO,)  # its one configured camera, for every task


def test_act_padded_frames_do_not_enter_the_loss(norm_stats):
    """Neither as L1 targets nor through the CVAE encoder (they are masked attention keys)."""
    policy = _policy("act", norm_stats)
    b = _batch()
    changed = dict(b, **{ACTION: b[ACTION].clone()})
    changed[ACTION][0, -5:] += 100.0  # only the padded frames of example 0
    torch.manual_seed(3)
    l1, _ = policy.compute_loss(b)
    torch.manual_seed(3)
    l2, _ = policy.compute_loss(changed)
    assert l2.item() == pytest.approx(l1.item(), rel=1e-5)
    changed[ACTION][0, 0] += 1.0  # a valid frame does change it
    torch.manual_seed(3)
    assert policy.compute_loss(changed)[0].item() != pytest.approx(l1.item(), rel=1e-5)


def test_dp_sampling_is_deterministic_given_noise_and_keeps_the_prefix(norm_stats):
    policy = _policy("dp", norm_stats).eval()
    obs = _obs(B=2)
    g = torch.Generator().manual_seed(5)
    noise = torch.randn(2, 25, EMB.action_dim, generator=g)
    a = policy.sample_actions(obs, noise=noise)
    assert torch.equal(a, policy.sample_actions(obs, noise=noise))
    assert not torch.allclose(a, policy.sample_actions(obs, noise=torch.randn(2, 25, EMB.action_dim, generator=g)))
    prefix = torch.randn(2, 4, EMB.action_dim, generator=g)
    b = policy.sample_actions(obs, noise=noise, prefix=prefix)
    assert torch.equal(b[:, :4], prefix)
    assert not torch.allclose(b[:, 4:], a[:, 4:])  # the inpainted prefix steers the rest
    assert policy.sample_actions(obs, noise=noise, steps=3).shape == (2, 25, EMB.action_dim)


@pytest.mark.slow
def test_dp_sampled_chunks_reproduce_a_memorized_toy_batch(norm_stats):
    # The control that matters for acting: after training on a batch, DDIM's samples must come back
    # to its chunks (a low diffusion loss alone does not show it; see experiments/dp_prediction.py).
    torch.set_num_threads(1)
    policy = _policy("dp", norm_stats, down_dims=(32, 64))
    assert policy.config.prediction == "sample"
    batch = _batch(B=4)
    t = torch.linspace(0, 1, 25)[None, :, None]
    g = torch.Generator().manual_seed(0)
    batch[ACTION] = 1.5 * torch.sin(3 * t * (1 + 2 * torch.rand(4, 1, EMB.action_dim, generator=g))
                                    + 6.28 * torch.rand(4, 1, EMB.action_dim, generator=g))
    batch["action_is_pad"][:] = False
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    for _ in range(150):
        loss, _ = policy.compute_loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
    obs = {k: v for k, v in batch.items() if k not in (ACTION, "action_is_pad")}
    chunk = policy.sample_actions(obs, noise=torch.randn(4, 25, EMB.action_dim, generator=g))
    mse, mean_mse = ((chunk - batch[ACTION]) ** 2).mean().item(), (batch[ACTION] ** 2).mean().item()
    assert mse < 0.3 * mean_mse, (mse, mean_mse)


def test_dp_checkpoints_from_before_the_prediction_field_predicted_noise(norm_stats, tmp_path):
    d = _policy("dp", norm_stats).save_pretrained(tmp_path / "ck")
    meta = json.loads((d / "config.json").read_text())
    assert meta["config"]["prediction"] == "sample"
    del meta["config"]["prediction"]
    (d / "config.json").write_text(json.dumps(meta))
    assert load_baseline(d).config.prediction == "epsilon"
    meta["config"]["prediction"] = "v"
    (d / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="prediction must be"):
        load_baseline(d)


def test_act_is_deterministic_and_ignores_noise(norm_stats):
    policy = _policy("act", norm_stats).eval()
    obs = _obs(B=2)
    a = policy.sample_actions(obs)
    assert torch.equal(a, policy.sample_actions(obs, noise=torch.randn(2, 25, EMB.action_dim)))
    assert not torch.allclose(a, policy.sample_actions(_obs(B=2, seed=9)))  # it does read the observation


def test_act_temporal_ensembling(norm_stats):
    m, stride, H = 0.3, 4, 25
    raw = _policy("act", norm_stats, seed=2).eval()
    ens = _policy("act", norm_stats, seed=2, temporal_ensemble=m, ensemble_stride=stride).eval()
    o1, o2, o3 = _obs(B=1, seed=1), _obs(B=1, seed=2), _obs(B=1, seed=3)
    c1, c2, c3 = (raw.sample_actions(o) for o in (o1, o2, o3))
    assert torch.equal(ens.sample_actions(o1), c1)  # nothing to average yet
    out2 = ens.sample_actions(o2)
    w0, w1 = 1.0, math.exp(-m)  # the older chunk weighs more (ACT's w_i = exp(-m i))
    torch.testing.assert_close(out2[:, : H - stride], (w0 * c1[:, stride:] + w1 * c2[:, : H - stride]) / (w0 + w1))
    torch.testing.assert_close(out2[:, H - stride:], c2[:, H - stride:])
    out3 = ens.sample_actions(o3)
    w2 = math.exp(-2 * m)
    expect = (w0 * c1[:, 2 * stride:] + w1 * c2[:, stride: H - stride] + w2 * c3[:, : H - 2 * stride]) / (w0 + w1 + w2)
    torch.testing.assert_close(out3[:, : H - 2 * stride], expect)
    ens.reset()  # a new episode starts from scratch
    assert torch.equal(ens.sample_actions(o3), c3)


@pytest.mark.parametrize("kind", KINDS)
def test_save_load_round_trip_is_bit_exact(kind, norm_stats, tmp_path):
    policy = _policy(kind, norm_stats)
    with torch.no_grad():  # move every weight off its init so the check covers all of them
        for p in policy.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    policy.eval()
    d = policy.save_pretrained(tmp_path / kind)
    assert {p.name for p in d.iterdir()} == {"model.safetensors", "config.json", "norm_stats.json"}
    for loaded in (load_baseline(d), Omega0Policy.from_pretrained(d)):  # the rollout's loader dispatches
        assert type(loaded) is type(policy) and loaded.config == policy.config
        assert loaded.norm_stats == policy.norm_stats
        sd, ld = policy.state_dict(), loaded.state_dict()
        assert sd.keys() == ld.keys() and all(torch.equal(sd[k], ld[k]) for k in sd)
        loaded.eval()
        noise = torch.randn(2, 25, EMB.action_dim, generator=torch.Generator().manual_seed(0))
        assert torch.equal(policy.sample_actions(_obs(), noise=noise), loaded.sample_actions(_obs(), noise=noise))
    other = DiffusionPolicy if kind == "act" else ACTPolicy
    with pytest.raises(CheckpointError, match="holds a"):
        other.from_pretrained(d)


def test_a_few_steps_reduce_the_loss_on_a_toy_batch(norm_stats):
    batch = _batch(B=4)
    for kind in KINDS:
        policy = _policy(kind, norm_stats)
        opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
        losses = []
        for _ in range(25):
            torch.manual_seed(0)  # the same noise, timesteps and crops every step: only the weights change
            loss, _ = policy.compute_loss(batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        assert losses[-1] < 0.7 * losses[0], (kind, losses[0], losses[-1])


def test_norm_stats_are_required_and_must_fit(norm_stats, tmp_path):
    cfg = get_baseline_config("act", "tiny")
    with pytest.raises(ValueError, match="needs norm_stats"):
        ACTPolicy(cfg, None)
    rng = np.random.default_rng(0)
    inspire = NormStats.from_arrays(rng.normal(size=(20, 47)).astype(np.float32),
                                    rng.normal(size=(20, 66)).astype(np.float32), "g1_inspire")
    with pytest.raises(ValueError, match="embodiment"):
        DiffusionPolicy(get_baseline_config("dp", "tiny"), inspire)
    d = _policy("dp", norm_stats).save_pretrained(tmp_path / "ck")
    (d / "norm_stats.json").unlink()
    with pytest.raises(CheckpointError, match="missing 'norm_stats.json'"):
        Omega0Policy.from_pretrained(d)
    # other stats than the ones it was saved with are refused, never used silently
    d = _policy("dp", norm_stats).save_pretrained(tmp_path / "ck2")
    shifted = NormStats.from_arrays(rng.normal(size=(20, EMB.state_dim)).astype(np.float32),
                                    rng.normal(size=(20, 66)).astype(np.float32), "g1_dex3")
    shifted.save(d / "norm_stats.json")
    with pytest.raises(CheckpointError, match="fingerprint"):
        load_baseline(d)


def test_bad_checkpoints_are_refused(norm_stats, tmp_path):
    d = _policy("act", norm_stats).save_pretrained(tmp_path / "ck")
    meta = json.loads((d / "config.json").read_text())
    meta["config"]["dim"] = 64  # the weights were saved at dim 32
    meta["config"]["ff"] = 64
    (d / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="has shape"):
        load_baseline(d)
    meta["config"]["heads"] = 3  # 64 is not divisible by 3
    (d / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="divisible"):
        load_baseline(d)
    meta["policy"] = "bc"
    (d / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="unknown baseline 'bc'"):
        Omega0Policy.from_pretrained(d)


def test_bad_inputs_are_refused(norm_stats):
    for kind in KINDS:
        policy = _policy(kind, norm_stats).eval()
        obs = _obs(B=2)
        with pytest.raises(KeyError, match="observation.images.ego"):
            policy.sample_actions({k: v for k, v in obs.items() if k != IMAGE_EGO})
        with pytest.raises(ValueError, match="uint8"):
            policy.sample_actions(dict(obs, **{IMAGE_EGO: obs[IMAGE_EGO].float()}))
        with pytest.raises(ValueError, match=r"\(B, H, W, 3\)"):
            policy.sample_actions(dict(obs, **{IMAGE_EGO: obs[IMAGE_EGO][..., :1]}))
        with pytest.raises(ValueError, match="observation.state"):
            policy.sample_actions(dict(obs, **{STATE: torch.zeros(2, 7)}))
        with pytest.raises(ValueError, match="noise has shape"):
            policy.sample_actions(obs, noise=torch.zeros(2, 10, EMB.action_dim))
        with pytest.raises(ValueError, match="prefix has shape"):
            policy.sample_actions(obs, prefix=torch.zeros(2, 3, 5))
        with pytest.raises(ValueError, match="batch 'action' has shape"):
            policy.compute_loss(dict(_batch(), **{ACTION: torch.zeros(3, 10, EMB.action_dim)}))
        with pytest.raises(ValueError, match="batch sizes differ"):
            policy.compute_loss(dict(_batch(), **{STATE: torch.zeros(2, EMB.state_dim)}))


def test_configs_validate():
    with pytest.raises(ValueError, match="view must be a camera view"):
        get_baseline_config("act", "tiny", view="observation.depth.exo")
    with pytest.raises(ValueError, match="kernel_size must be odd"):
        get_baseline_config("dp", "tiny", kernel_size=4)
    with pytest.raises(ValueError, match="crop_size"):
        get_baseline_config("dp", "tiny", crop_size=64)
    with pytest.raises(ValueError, match="unknown DPConfig fields"):
        get_baseline_config("dp", "tiny", kl_weight=1.0)
    with pytest.raises(KeyError, match="did you mean 'act'"):
        get_baseline_config("atc", "tiny")
    with pytest.raises(KeyError, match="did you mean 'sim'"):
        get_baseline_config("dp", "simm")
    assert (get_baseline_config("act", "sim", view=IMAGE_EXO, **{"backbone.widths": (8, 8, 8, 8)}).backbone.widths
            == (8,) * 4)
    for kind in KINDS:  # the presets build (sim sizes are what the benchmark trains)
        assert get_baseline_config(kind, "sim").horizon == 25
