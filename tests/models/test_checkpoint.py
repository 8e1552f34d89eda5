import json

import pytest
import torch
from safetensors.torch import load_file, save_file

from omega0.models import CheckpointError, Omega0Policy

from model_fixtures import make_policy, raw_observation


def _trained(norm_stats, **kw):
    policy = make_policy(norm_stats, **kw)
    with torch.no_grad():
        for p in policy.parameters():
            if p.requires_grad:
                p.add_(torch.randn_like(p) * 0.05)  # move off the zero init so samples are informative
    return policy


def test_round_trip_gives_identical_samples(norm_stats, tmp_path):
    policy = _trained(norm_stats)
    policy.save_pretrained(tmp_path / "ckpt")
    assert sorted(f.name for f in (tmp_path / "ckpt").iterdir()) == ["config.json", "model.safetensors",
                                                                     "norm_stats.json"]
    torch.manual_seed(123)  # a different seed: the loaded weights must come from the file
    loaded = Omega0Policy.from_pretrained(tmp_path / "ckpt")
    obs = raw_observation(B=2)
    noise = torch.randn(2, 25, 66)
    prefix = torch.randn(2, 3, 66)
    assert torch.equal(policy.sample_actions(obs, prefix=prefix, noise=noise),
                       loaded.sample_actions(obs, prefix=prefix, noise=noise))
    assert loaded.encoder_fingerprints() == policy.encoder_fingerprints()
    assert loaded.norm_stats == policy.norm_stats
    assert loaded.config == policy.config


def test_missing_parts_fail_loudly(norm_stats, tmp_path):
    policy = make_policy(norm_stats)
    for name in ("model.safetensors", "config.json", "norm_stats.json"):
        d = policy.save_pretrained(tmp_path / name)
        (d / name).unlink()
        with pytest.raises(CheckpointError, match=name):
            Omega0Policy.from_pretrained(d)


def test_one_checkpoint_error_for_policies_and_trainer_checkpoints(tmp_path):
    """`except CheckpointError` catches a policy's and a trainer checkpoint's errors, imported from either."""
    from omega0.training import checkpoint as ckpt_io

    assert ckpt_io.CheckpointError is CheckpointError
    with pytest.raises(CheckpointError, match="does not exist"):
        ckpt_io.latest_checkpoint(tmp_path / "missing")
    with pytest.raises(ckpt_io.CheckpointError, match="config.json"):
        Omega0Policy.from_pretrained(tmp_path)


def test_mismatches_fail_loudly(norm_stats, tmp_path):
    policy = make_policy(norm_stats)
    d = policy.save_pretrained(tmp_path / "a")
    # weights that do not fit the config
    meta = json.loads((d / "config.json").read_text())
    meta["config"]["dit"]["depth"] = 3
    (d / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="missing"):
        Omega0Policy.from_pretrained(d)
    # a tensor of the wrong shape
    d = policy.save_pretrained(tmp_path / "b")
    t = load_file(str(d / "model.safetensors"))
    t["dit.inp.weight"] = torch.zeros(3, 3)
    save_file(t, str(d / "model.safetensors"))
    with pytest.raises(CheckpointError, match="dit.inp.weight"):
        Omega0Policy.from_pretrained(d)
    # frozen encoder weights changed behind the policy's back
    d = policy.save_pretrained(tmp_path / "c")
    t = load_file(str(d / "model.safetensors"))
    k = next(k for k in t if k.startswith("encoders.vjepa."))
    t[k] = t[k] + 1
    save_file(t, str(d / "model.safetensors"))
    with pytest.raises(CheckpointError, match="fingerprint"):
        Omega0Policy.from_pretrained(d)
    # norm stats edited after saving
    d = policy.save_pretrained(tmp_path / "d")
    ns = json.loads((d / "norm_stats.json").read_text())
    (d / "norm_stats.json").write_text(json.dumps(_perturb(ns)))
    with pytest.raises(CheckpointError, match="norm stats"):
        Omega0Policy.from_pretrained(d)
    # not a policy config
    d = policy.save_pretrained(tmp_path / "e")
    (d / "config.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(CheckpointError, match="omega0-policy"):
        Omega0Policy.from_pretrained(d)


def _perturb(obj):
    """Change the first float found in a nested JSON structure."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            new = _perturb(v)
            if new is not v:
                return {**obj, k: new}
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            new = _perturb(v)
            if new is not v:
                return obj[:i] + [new] + obj[i + 1:]
    if isinstance(obj, float):
        return obj + 0.5
    return obj


def test_ablation_round_trip(norm_stats, tmp_path):
    policy = _trained(norm_stats, use_video_queries=False, use_state=False, image_encoder="wan")
    loaded = Omega0Policy.from_pretrained(policy.save_pretrained(tmp_path / "x"))
    noise = torch.randn(1, 25, 66)
    obs = raw_observation()
    assert torch.equal(policy.sample_actions(obs, noise=noise), loaded.sample_actions(obs, noise=noise))
