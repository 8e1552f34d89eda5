"""Merging datasets: episodes in order, videos copied packet by packet where the encodings agree."""

import numpy as np
import pytest

from omega0.data import DatasetMeta, OmegaDataset
from omega0.data.format import read_episode_stats
from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, STATE
from omega0.data.merge import merge_datasets
from omega0.data.stats import IMAGE_STAT_NAMES
from omega0.data.synth import write_synthetic
from omega0.data.validate import validate_dataset
from omega0.data.video import VideoConfig

VIEWS = (IMAGE_EGO, DEPTH_EXO)


def _episodes(root):
    ds = OmegaDataset(root, views=VIEWS, load_future=False)
    return [ds.read_episode(i, keys=[*VIEWS, STATE, ACTION, "task"]) for i in range(ds.meta.num_episodes)]


@pytest.mark.slow
def test_merge_copies_the_videos_exactly_and_validates(tmp_path, monkeypatch):
    a = write_synthetic(tmp_path / "a", episodes=3, frames=10, image_size=(32, 32), views=VIEWS, seed=0)
    b = write_synthetic(tmp_path / "b", episodes=2, frames=9, image_size=(32, 32), views=VIEWS, seed=1)
    import omega0.data.writer as writer

    encodes = []
    encode = writer.encode_video
    monkeypatch.setattr(writer, "encode_video", lambda *a, **k: encodes.append(a[0]) or encode(*a, **k))
    assert merge_datasets(tmp_path / "m", [a, b], progress=False) == 5
    assert encodes == []  # nothing encoded again
    import omega0.data.dataset as dataset

    reads = []
    read = dataset.OmegaDataset.read_episode
    monkeypatch.setattr(dataset.OmegaDataset, "read_episode",
                        lambda self, i, keys=None: reads.append(tuple(keys or ())) or read(self, i, keys=keys))
    assert merge_datasets(tmp_path / "m2", [a, b], progress=False) == 5
    assert reads and not any(set(k) & set(VIEWS) for k in reads)  # and no view's frames decoded
    want, got = _episodes(a) + _episodes(b), _episodes(tmp_path / "m")
    for w, g in zip(want, got, strict=True):
        assert g["task"] == w["task"]
        for key in (*VIEWS, STATE, ACTION):
            np.testing.assert_array_equal(g[key], w[key])  # the same decoded frames, bit for bit
    # the image statistics are the inputs' stored ones (no frame was decoded to recompute them)
    stored = read_episode_stats(a, VIEWS) + read_episode_stats(b, VIEWS)
    assert read_episode_stats(tmp_path / "m", VIEWS) == stored and set(stored[0][IMAGE_EGO]) == set(IMAGE_STAT_NAMES)
    rep = validate_dataset(tmp_path / "m", decode=True)
    assert not rep.errors, rep.errors
    frames = [DatasetMeta.load(d).num_frames for d in (a, b, tmp_path / "m")]
    assert frames[2] == frames[0] + frames[1]


def test_merge_reencodes_inputs_encoded_otherwise(tmp_path):
    a = write_synthetic(tmp_path / "a", episodes=1, frames=8, image_size=(32, 32), views=VIEWS, seed=0)
    b = write_synthetic(tmp_path / "b", episodes=1, frames=8, image_size=(32, 32), views=VIEWS, seed=1,
                        video_config=VideoConfig(codec="ffv1", pix_fmt="bgr0", gop=1, fallback_codec="ffv1"))
    assert merge_datasets(tmp_path / "m", [a, b], progress=False) == 2
    got, lossless = _episodes(tmp_path / "m")[1], _episodes(b)[0]
    np.testing.assert_array_equal(got[DEPTH_EXO], lossless[DEPTH_EXO])  # depth is lossless either way
    assert np.abs(got[IMAGE_EGO].astype(int) - lossless[IMAGE_EGO].astype(int)).mean() < 20  # re-encoded, lossy
    assert not validate_dataset(tmp_path / "m").errors
    with pytest.raises(FileExistsError):
        merge_datasets(tmp_path / "m", [a])


def test_the_writer_refuses_bad_image_stats_and_keeps_what_it_wrote(tmp_path):
    from omega0.data.format import DatasetMeta
    from omega0.data.merge import _cut_videos
    from omega0.data.writer import DatasetWriter, video_config_from_info

    a = write_synthetic(tmp_path / "a", episodes=1, frames=8, image_size=(32, 32), views=VIEWS, seed=0)
    meta = DatasetMeta.load(a)
    ep = {k: v for k, v in _episodes(a)[0].items() if k not in VIEWS}
    good = read_episode_stats(a, VIEWS)[0]
    w = DatasetWriter.create(tmp_path / "out", embodiment=meta.embodiment.name, fps=meta.fps, views=VIEWS,
                             image_size=(32, 32), has_smpl=False, video_config=video_config_from_info(meta.info))
    with w:
        w.add_episode(ep, encoded=_cut_videos(meta, 0, tmp_path, meta.fps), image_stats=good)
        bad = {IMAGE_EGO: {"mean": good[IMAGE_EGO]["mean"]}, DEPTH_EXO: good[DEPTH_EXO]}
        with pytest.raises(ValueError, match=r"episode 1: image_stats\['observation.images.ego'\] must hold"):
            w.add_episode(ep, encoded=_cut_videos(meta, 0, tmp_path, meta.fps), image_stats=bad)
        with pytest.raises(ValueError, match="episode 1: image_stats for .* not an encoded view"):
            w.add_episode(ep, encoded={IMAGE_EGO: _cut_videos(meta, 0, tmp_path, meta.fps)[IMAGE_EGO]},
                          image_stats=good)
    assert DatasetMeta.load(tmp_path / "out").num_episodes == 1
    assert read_episode_stats(tmp_path / "out", VIEWS) == [good]
    assert not validate_dataset(tmp_path / "out", decode=True).errors
