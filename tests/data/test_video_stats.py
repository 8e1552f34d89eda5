import numpy as np
import pytest

from omega0.data.stats import RunningStats, stats_dict
from omega0.data.video import VideoReader, append_video, count_frames, encode_video, truncate_video


def test_running_stats_merge_is_exact(rng):
    parts = [rng.normal(k, 1 + k, (n, 5)) for k, n in enumerate((1, 17, 300))]
    run = RunningStats(5)
    for p in parts:
        run.update(p)
    x = np.concatenate(parts)
    np.testing.assert_allclose(run.mean, x.mean(0), rtol=1e-12)
    np.testing.assert_allclose(run.std, x.std(0), rtol=1e-10)
    np.testing.assert_array_equal(run.min, x.min(0))
    assert run.count == len(x)
    d = stats_dict(x)
    assert set(d) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    np.testing.assert_allclose(d["q50"], np.median(x, 0))


def test_depth_video_is_lossless_across_appends_and_truncation(tmp_path, rng):
    a = rng.integers(0, 65535, (7, 16, 16), dtype=np.uint16)
    b = rng.integers(0, 65535, (5, 16, 16), dtype=np.uint16)
    encode_video(tmp_path / "a.mp4", a, 30, depth=True)
    encode_video(tmp_path / "b.mp4", b, 30, depth=True)
    dst = tmp_path / "d.mp4"
    assert append_video(dst, tmp_path / "a.mp4", 0, 30) == 0.0
    assert append_video(dst, tmp_path / "b.mp4", 7, 30) == pytest.approx(7 / 30)
    assert count_frames(dst) == 12
    r = VideoReader(dst, 30, depth=True)
    np.testing.assert_array_equal(r.read_all(), np.concatenate([a, b]))
    np.testing.assert_array_equal(r.get([9, 2, 9]), np.stack([b[2], a[2], b[2]]))
    truncate_video(dst, 7, 30)
    np.testing.assert_array_equal(VideoReader(dst, 30, depth=True).read_all(), a)
    with pytest.raises(IndexError, match="past the end"):
        VideoReader(dst, 30, depth=True).get([7])


def test_rgb_reader_sequential_windows_decode_once(tmp_path):
    T = 40
    frames = np.zeros((T, 32, 32, 3), np.uint8)
    for t in range(T):
        frames[t] = 6 * t  # a distinct grey level per frame
        frames[t, 8:16, t % 24 : t % 24 + 8] = 255
    encode_video(tmp_path / "v.mp4", frames, 30)
    r = VideoReader(tmp_path / "v.mp4", 30, cache_frames=32)
    for t in range(T - 5):
        win = r.get(range(t, t + 5))
        # right frames, in order
        assert np.abs(win[:, 20:, :, 0].astype(int) - 6 * np.arange(t, t + 5)[:, None, None]).mean() < 2
    assert r.decoded <= T + 4
    with pytest.raises(ValueError, match="uint8"):
        encode_video(tmp_path / "bad.mp4", frames.astype(np.float32), 30)
