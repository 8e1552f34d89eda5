"""Frozen-feature caches: read back identical to computing them; missing/stale caches say how to build."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from omega0.data import NormStats
from omega0.data.keys import IMAGE_EGO, IMAGE_EXO
from omega0.training.cache import CacheError, FeatureCache, build_cache, policy_cache_spec
from omega0.training.config import get_train_config, resolve_config
from omega0.training.data import FINGERPRINT_TO_CACHE, CacheSet, FrameViewDataset, collate
from omega0.training.recipes import build_policy, make_recipe

VIEWS = (IMAGE_EGO, IMAGE_EXO)


def _items(root, policy, frames, cached: bool):
    norm = policy.norm_stats
    caches = None
    if cached:
        fps = policy.encoder_fingerprints()
        caches = CacheSet({FINGERPRINT_TO_CACHE[k]: v for k, v in fps.items()}, policy.config.future_frames).open(root)
    ds = FrameViewDataset(root, frames, VIEWS, horizon=policy.config.horizon, future_frames=policy.config.future_frames,
                          norm_stats=norm, caches=caches, load_future=True)
    return collate([ds[i] for i in range(len(ds))])


def test_cached_features_equal_online(tiny_cached):
    policy = build_policy(get_train_config("tiny", "stage2"), NormStats.from_dataset(tiny_cached))
    frames = torch.tensor([0, 5, 13, 14, 20, 27])  # episode starts, middles and ends (future padding)
    cached = _items(tiny_cached, policy, frames.numpy(), cached=True)
    raw = _items(tiny_cached, policy, frames.numpy(), cached=False)
    assert "features.image" in cached and IMAGE_EGO not in cached  # nothing decoded on the cached path
    online = policy.encode_observation(raw, future=True)
    # the stand-in VLM pads instructions without a mask, so compare it row by row (unbatched)
    online["features.vlm"] = torch.cat([
        policy.encode_observation({k: (v[i: i + 1] if torch.is_tensor(v) else v[i: i + 1]) for k, v in raw.items()
                                   if k not in ("episode_index", "frame_index", "index")})["features.vlm"]
        for i in range(len(raw["task"]))])
    for key in ("features.image", "features.vlm", "features.future_mask", "features.text_mask"):
        torch.testing.assert_close(cached[key], online[key].cpu(), atol=1e-5, rtol=0, msg=key)
    # The streamed Wan cache sees the episode's earlier frames as causal context, so it equals the
    # per-row window only at an episode's first row (how far it is elsewhere: benchmarks/cache.py).
    starts = torch.as_tensor(raw["frame_index"]) == 0
    assert int(starts.sum()) >= 1
    torch.testing.assert_close(cached["features.future"][starts], online["features.future"][starts].cpu(),
                               atol=1e-4, rtol=0)
    m = cached["features.text_mask"]
    torch.testing.assert_close(cached["features.text"][m], online["features.text"][m], atol=1e-5, rtol=0)
    assert not cached["features.future_mask"].all()  # the episode end pads the future window
    torch.testing.assert_close(cached["view"], online["view"].cpu())


@pytest.mark.slow
def test_action_vlm_features_read_back_identical(tiny_dataset, tmp_path):
    """The Stage-1 VLM's features through the cache equal ActionVLM.features on the same frames."""
    from omega0.models.vlm import ActionVLM

    torch.manual_seed(0)
    vlm = ActionVLM.tiny()
    ckpt = vlm.save_pretrained(tmp_path / "vlm")
    cfg = resolve_config("tiny", "stage2", [f"vlm_checkpoint={ckpt}"])
    policy = build_policy(cfg, NormStats.from_dataset(tiny_dataset))
    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root, ignore=shutil.ignore_patterns("cache"))
    build_cache(root, policy_cache_spec(policy, "vlm", (IMAGE_EGO,)), batch_size=4, progress=False)
    fp = policy.encoder_fingerprints()["vlm"]
    cache = FeatureCache(root, "vlm", fp, policy.config.future_frames)
    from omega0.data import OmegaDataset

    ds = OmegaDataset(root, views=(IMAGE_EGO,), load_future=False)
    frames = [0, 7, 30]
    imgs = torch.stack([ds[f][IMAGE_EGO] for f in frames])
    direct = vlm.features(torch.zeros(3, dtype=torch.long), imgs, [ds[f]["task"] for f in frames])
    for i, f in enumerate(frames):
        torch.testing.assert_close(cache.row(f, IMAGE_EGO)["features.vlm"], direct[i], atol=1e-5, rtol=0)
    # a different VLM (other weights) looks for another cache: stale, with the build command
    torch.manual_seed(1)
    other = ActionVLM.tiny(seed=1)
    ckpt2 = other.save_pretrained(tmp_path / "vlm2")
    p2 = build_policy(resolve_config("tiny", "stage2", [f"vlm_checkpoint={ckpt2}"]), policy.norm_stats)
    with pytest.raises(CacheError, match="stale"):
        FeatureCache(root, "vlm", p2.encoder_fingerprints()["vlm"], 8)


def test_missing_and_stale_caches_print_the_command(tiny_cached, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(tiny_cached, root, ignore=shutil.ignore_patterns("cache"))
    cfg = resolve_config("tiny", "stage2", [f"datasets={root}"])
    with pytest.raises(CacheError) as err:
        make_recipe(cfg)
    assert f"omega0 cache build --dataset {root} --encoder t5 --config tiny" in str(err.value)
    # caches built for the default encoders are stale for a policy with other random encoders
    shutil.copytree(tiny_cached / "cache", root / "cache")
    with pytest.raises(CacheError, match="stale") as err:
        make_recipe(resolve_config("tiny", "stage2", [f"datasets={root}", "init_seed=7"]))
    assert f"omega0 cache build --dataset {root} --encoder t5 --config tiny init_seed=7" in str(err.value)
    # a dataset that changed since the cache was built
    idx = next((root / "cache").glob("vjepa-*")) / "index.json"
    info = json.loads(idx.read_text())
    info["episode_lengths"][0] += 1
    idx.write_text(json.dumps(info))
    with pytest.raises(CacheError, match="stale cache"):
        make_recipe(cfg)
    # an interrupted build (.tmp dir) is never taken for a cache
    d = idx.parent
    shutil.move(d, root / "cache" / f".tmp-{d.name}-123")
    with pytest.raises(CacheError, match="missing 'vjepa'"):
        make_recipe(cfg)
    # build_caches=true builds what is missing or stale, then trains from the caches
    recipe = make_recipe(resolve_config("tiny", "stage2", [f"datasets={root}", "build_caches=true"]))
    assert "features.image" in recipe.train_dataset[0]
    assert (d / "index.json").is_file()


def test_cached_training_never_runs_frozen_encoders(tiny_cached, tmp_path):
    from omega0.training.trainer import Trainer

    cfg = resolve_config("tiny", "stage2", [f"datasets={tiny_cached}", "steps=1", "tensorboard=false"])
    recipe = make_recipe(cfg)
    inner = recipe.build_model

    def build():
        policy = inner()

        def boom(*a, **k):
            raise AssertionError("a frozen encoder ran on the cached training path")

        for name in ("image", "text", "future", "vlm"):
            setattr(policy.encoders, name, boom)
        return policy

    recipe.build_model = build
    res = Trainer(cfg, recipe, tmp_path / "run").fit()
    assert res.step == 1 and res.losses[0] > 0
