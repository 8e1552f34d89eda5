"""Merging datasets: episodes in order, videos copied packet by packet where the encodings agree."""

import numpy as np
import pytest

from omega0.data import DatasetMeta, OmegaDataset
from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, STATE
from omega0.data.merge import merge_datasets
from omega0.data.synth import write_synthetic
from omega0.data.validate import validate_dataset
from omega0.data.video import VideoConfig

VIEWS = (IMAGE_EGO, DEPTH_EXO)


def _episodes(root):
    ds = OmegaDataset(root, views=VIEWS, load_future=False)
    return [ds.read_episode(i, keys=[*VIEWS, STATE, ACTION, "task"]) for i in range(ds.meta.num_episodes)]


def test_merge_copies_the_videos_exactly_and_validates(tmp_path, monkeypatch):
    a = write_synthetic(tmp_path / "a", episodes=3, frames=10, image_size=(32, 32), views=VIEWS, seed=0)
    b = write_synthetic(tmp_path / "b", episodes=2, frames=9, image_size=(32, 32), views=VIEWS, seed=1)
    import omega0.data.writer as writer

    encodes = []
    encode = writer.encode_video
    monkeypatch.setattr(writer, "encode_video", lambda *a, **k: encodes.append(a[0]) or encode(*a, **k))
    assert merge_datasets(tmp_path / "m", [a, b], progress=False) == 5
    assert encodes == []  # nothing decoded and encoded again
    want, got = _episodes(a) + _episodes(b), _episodes(tmp_path / "m")
    for w, g in zip(want, got, strict=True):
        assert g["task"] == w["task"]
        for key in (*VIEWS, STATE, ACTION):
            np.testing.assert_array_equal(g[key], w[key])  # the same decoded frames, bit for bit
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
