"""The streamed Wan future-latent cache against the per-row (reference) one.

Invariants: the one-pass stream at the t = 0 mod 4 grid IS diffusers' own chunked encoding;
row 0 of an episode equals the per-row target; windows do not change the result; the two
caches have the same shapes, dtypes and masks (padding past the end masked alike), different
keys, and targets within a measured relative L2 of each other.
"""

from __future__ import annotations

import pytest
import torch

from omega0.data import DatasetMeta, NormStats
from omega0.data.keys import IMAGE_EGO
from omega0.models.image_encoders import WanVideoEncoder
from omega0.training.cache import (
    CacheError,
    FeatureCache,
    build_cache,
    cache_key,
    policy_cache_spec,
)
from omega0.training.config import get_train_config
from omega0.training.recipes import build_policy

# Measured on this test's data (tiny preset, random-init Wan, seed 0, 1 thread): 0.132; the
# sim preset in benchmarks/cache.py gives 0.24. The streamed targets also see frames before
# o_t (up to stream_context() frames), which a random-init VAE weighs heavily. The bound is
# about twice the measured value: room for BLAS/thread differences, while a change that moves
# the streamed targets further from the per-row ones (context, phases, normalization) fails.
REL_L2_BOUND = 0.25


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def wan():
    torch.manual_seed(0)
    return WanVideoEncoder.tiny()


def _video(T: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(T, 24, 24, 3, generator=g) * 255).to(torch.uint8)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm())


def test_stream_on_the_first_grid_is_diffusers_chunked_encoding(wan):
    frames = _video(29)
    z = wan.encode_stream(frames)  # (16, T, h, w): latent f covers o_{f-3..f}
    ref = wan.encode_frames(frames[None])[0]  # (16, 1 + 7, h, w): diffusers' first frame + 4-frame chunks
    assert z.shape[:2] == (16, 29)
    torch.testing.assert_close(z[:, 0::4], ref, atol=1e-5, rtol=0)


def test_row0_is_the_reference_and_windows_change_nothing(wan):
    frames = _video(70, seed=1)
    z, m = wan.encode_episode(frames, 8)
    zr, mr = wan.encode_future(frames[:1], frames[1:9][None])
    torch.testing.assert_close(z[:1], zr, atol=1e-5, rtol=0)
    assert torch.equal(m[:1], mr)
    ctx = wan.stream_context()
    assert ctx > 0 and ctx % 4 == 0
    zw, mw = wan.encode_episode(frames, 8, window=12)  # 6 windows, each with ctx frames of lead-in
    torch.testing.assert_close(zw, z, atol=1e-5, rtol=0)
    assert torch.equal(mw, m)


def test_each_target_ends_at_its_last_frame(wan):
    """Alignment in every phase t mod 4: row t's target j depends on o_{t+4(j+1)} and on no
    later frame (causal), so it covers o_{t+4j+1 .. t+4j+4}'s end exactly, as the per-row one."""
    frames = _video(40, seed=2)
    z, _ = wan.encode_episode(frames, 8)
    for t in (8, 9, 10, 11):
        for j in (0, 1):
            last = t + 4 * (j + 1)
            for f, changes in ((last, True), (last + 1, False)):
                other = frames.clone()
                other[f] = 255 - other[f]
                zo, _ = wan.encode_episode(other, 8)
                assert bool((zo[t, :, j] - z[t, :, j]).abs().max() > 1e-4) == changes, (t, j, f)


def test_streamed_cache_matches_the_reference_cache(tmp_path):
    from omega0.data.synth import write_synthetic

    root = write_synthetic(tmp_path / "ds", episodes=2, frames=20, image_size=(32, 32), views=(IMAGE_EGO,), seed=0)
    policy = build_policy(get_train_config("tiny", "stage2"), NormStats.from_dataset(root))
    fp, K = policy.encoder_fingerprints()["future"], policy.config.future_frames
    assert cache_key("wan", fp, K, "stream") != cache_key("wan", fp, K, "reference")
    views = (IMAGE_EGO,)
    build_cache(root, policy_cache_spec(policy, "wan", views, wan_mode="reference"), batch_size=8, progress=False)
    with pytest.raises(CacheError, match="missing 'wan'"):  # the reference cache is never read as the streamed one
        FeatureCache(root, "wan", fp, K)
    build_cache(root, policy_cache_spec(policy, "wan", views), batch_size=8, progress=False)
    st, ref = FeatureCache(root, "wan", fp, K), FeatureCache(root, "wan", fp, K, wan_mode="reference")
    assert st.dir != ref.dir and st.info["wan_mode"] == "stream" and ref.info["wan_mode"] == "reference"
    assert st.info["features"] == ref.info["features"]  # shapes and dtypes
    meta = DatasetMeta.load(root)
    num = den = 0.0
    masked = 0
    for ep in meta.episodes:
        a, b = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        for f in range(a, b):
            s, r = st.row(f, IMAGE_EGO), ref.row(f, IMAGE_EGO)
            assert torch.equal(s["features.future_mask"], r["features.future_mask"]), f
            valid = torch.arange(1, K // 4 + 1) * 4 + (f - a) < (b - a)  # no frame past the end
            assert torch.equal(r["features.future_mask"], valid), f
            m = r["features.future_mask"]
            masked += int((~m).sum())
            assert not s["features.future"][:, ~m].any()  # masked streamed targets are zero
            if f == a:
                torch.testing.assert_close(s["features.future"], r["features.future"], atol=1e-5, rtol=0)
            num += float((s["features.future"][:, m] - r["features.future"][:, m]).pow(2).sum())
            den += float(r["features.future"][:, m].pow(2).sum())
    assert masked > 0  # the episode ends pad the window
    assert (num / den) ** 0.5 < REL_L2_BOUND
