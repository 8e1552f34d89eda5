import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from omega0.data import DatasetError, DatasetMeta, DatasetWriter, OmegaDataset, make_dataloader
from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, SMPL, STATE, VIEW_KEYS
from omega0.data.synth import synth_episode

SIZE = (32, 32)  # as tests/data/conftest.py
LENGTHS = (20, 24, 16)


def test_layout_is_lerobot_v30(tiny_dataset):
    info = json.loads((tiny_dataset / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 30 and info["embodiment"] == "g1_dex3" and info["views"] == list(VIEW_KEYS)
    assert info["total_episodes"] == 3 and info["total_frames"] == sum(LENGTHS)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert info["features"][STATE]["shape"] == [49] and len(info["features"][STATE]["names"]) == 49
    assert info["features"][DEPTH_EXO]["info"]["video.pix_fmt"] == "gray16le"
    assert info["features"][DEPTH_EXO]["info"]["video.is_depth_map"] is True
    for rel in ("data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet",
                "meta/stats.json"):
        assert (tiny_dataset / rel).is_file(), rel
    for key in VIEW_KEYS:  # episodes share one file per view
        assert (tiny_dataset / f"videos/{key}/chunk-000/file-000.mp4").is_file()
    eps = pq.read_table(tiny_dataset / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e[f"videos/{IMAGE_EGO}/from_timestamp"] for e in eps] == pytest.approx([0, 20 / 30, 44 / 30])
    assert not (tiny_dataset / "meta/.pending_episode.json").exists()
    stats = json.loads((tiny_dataset / "meta/stats.json").read_text())
    for key in (STATE, ACTION, SMPL):
        assert set(stats[key]) >= {"min", "max", "mean", "std", "count", "q01", "q50", "q99"}
        assert stats[key]["count"] == [sum(LENGTHS)]
    assert np.array(stats[IMAGE_EGO]["mean"]).shape == (3, 1, 1)


def test_round_trip_every_modality(tiny_dataset, tiny_episodes):
    ds = OmegaDataset(tiny_dataset, views=None)
    assert ds.views == VIEW_KEYS
    for e, src in enumerate(tiny_episodes):
        got = ds.read_episode(e)
        for key in (STATE, ACTION, SMPL):  # parquet: bit-exact
            assert got[key].dtype == np.float32
            np.testing.assert_array_equal(got[key], src[key])
        np.testing.assert_array_equal(got[DEPTH_EXO], src[DEPTH_EXO])  # depth: lossless
        assert got[DEPTH_EXO].dtype == np.uint16
        for key in (IMAGE_EGO, IMAGE_EXO):  # RGB: within codec tolerance
            assert got[key].shape == src[key].shape and got[key].dtype == np.uint8
            err = np.abs(got[key].astype(int) - src[key].astype(int))
            assert err.mean() < 4.0, (key, err.mean())
        assert got["task"] == src["task"]
        assert got["stages"] == src["stages"]
        np.testing.assert_allclose(got["timestamp"], np.arange(len(src[STATE])) / 30, atol=1e-6)
        np.testing.assert_array_equal(got["frame_index"], np.arange(len(src[STATE])))


def test_meta(tiny_dataset, tiny_episodes):
    meta = DatasetMeta.load(tiny_dataset)
    assert meta.fps == 30 and meta.embodiment.name == "g1_dex3" and meta.views == VIEW_KEYS
    assert meta.num_episodes == 3 and meta.num_frames == sum(LENGTHS)
    assert [e["length"] for e in meta.episodes] == list(LENGTHS)
    assert [e["dataset_from_index"] for e in meta.episodes] == [0, 20, 44]
    assert meta.tasks == [ep["task"] for ep in tiny_episodes]
    assert meta.episodes[1]["stages"] == tiny_episodes[1]["stages"]


def test_item_chunks_pads_and_future(tiny_dataset, tiny_episodes):
    H, K = 6, 3
    ds = OmegaDataset(tiny_dataset, horizon=H, future_frames=K, views=(IMAGE_EGO, DEPTH_EXO))
    assert len(ds) == sum(LENGTHS)
    src = tiny_episodes[0]
    i = 17  # episode 0 has 20 frames: a[17:23] runs 3 past the end
    item = ds[i]
    assert item["episode_index"] == 0 and item["frame_index"] == 17 and item["index"] == 17
    assert item["task"] == src["task"]
    np.testing.assert_array_equal(item[STATE].numpy(), src[STATE][17])
    want = src[ACTION][[17, 18, 19, 19, 19, 19]]
    np.testing.assert_array_equal(item[ACTION].numpy(), want)
    assert item["action_is_pad"].tolist() == [False, False, False, True, True, True]
    assert item["future_is_pad"].tolist() == [False, False, True]
    assert item[IMAGE_EGO].shape == (*SIZE, 3) and item[IMAGE_EGO].dtype == torch.uint8
    assert item[DEPTH_EXO].shape == SIZE and item[DEPTH_EXO].dtype == torch.uint16
    fut = item[f"future.{DEPTH_EXO}"]
    assert fut.shape == (K, *SIZE)
    np.testing.assert_array_equal(fut.numpy().astype(np.uint16), src[DEPTH_EXO][[18, 19, 19]])
    np.testing.assert_array_equal(item[DEPTH_EXO].numpy().astype(np.uint16), src[DEPTH_EXO][17])
    # first frame of the next episode is its own start, not a continuation
    nxt = ds[20]
    assert nxt["episode_index"] == 1 and nxt["frame_index"] == 0
    np.testing.assert_array_equal(nxt[ACTION].numpy(), tiny_episodes[1][ACTION][:H])
    assert not nxt["action_is_pad"].any()
    assert ds[-1]["index"] == len(ds) - 1
    with pytest.raises(IndexError):
        ds[len(ds)]
    no_future = OmegaDataset(tiny_dataset, horizon=H, load_future=False)
    assert f"future.{IMAGE_EGO}" not in no_future[3] and "future_is_pad" not in no_future[3]


def test_sequential_access_decodes_each_frame_about_once(tiny_dataset):
    ds = OmegaDataset(tiny_dataset, horizon=4, future_frames=4)
    for i in range(len(ds)):
        ds[i]
    decoded = sum(r.decoded for r in ds._readers.values())
    assert decoded <= 1.5 * len(ds), decoded  # O(n), not O(n * K)


def test_dataset_without_some_views_and_smpl(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "ego_only"
    with DatasetWriter.create(root, embodiment="g1_inspire", views=(IMAGE_EGO,), image_size=SIZE, has_smpl=False) as w:
        ep = synth_episode(rng, "g1_inspire", 12, SIZE, views=(IMAGE_EGO,), has_smpl=False)
        w.add_episode(ep)
    meta = DatasetMeta.load(root)
    assert meta.views == (IMAGE_EGO,) and not meta.has_smpl and meta.embodiment.state_dim == 47
    ds = OmegaDataset(root, horizon=4, future_frames=2)
    assert ds[0][STATE].shape == (47,)
    with pytest.raises(DatasetError, match="observation.images.exo"):
        OmegaDataset(root, views=(IMAGE_EXO,))
    with pytest.raises(DatasetError, match="g1_inspire.*g1_dex3|g1_dex3.*g1_inspire"):
        DatasetMeta.load(root, embodiment="g1_dex3")


def test_writer_rejects_bad_episodes(tmp_path, tiny_episodes):
    w = DatasetWriter.create(tmp_path / "ds", image_size=SIZE)
    good = tiny_episodes[0]
    with pytest.raises(ValueError, match="action.*shape"):
        w.add_episode({**good, ACTION: good[ACTION][:, :65]})
    bad = good[STATE].copy()
    bad[3, 4] = np.nan
    with pytest.raises(ValueError, match="NaN.*frame 3"):
        w.add_episode({**good, STATE: bad})
    act = good[ACTION].copy()
    act[2, 65] = 1.5
    with pytest.raises(ValueError, match="hand command right = 1.5 at frame 2"):
        w.add_episode({**good, ACTION: act})
    with pytest.raises(ValueError, match="uint16"):
        w.add_episode({**good, DEPTH_EXO: good[DEPTH_EXO].astype(np.float32)})
    with pytest.raises(ValueError, match="task"):
        w.add_episode({**good, "task": ""})
    assert w.num_episodes == 0
    with pytest.raises(FileExistsError):
        DatasetWriter.create(tmp_path / "ds")


def test_append_with_open_and_file_rollover(tmp_path, tiny_episodes):
    root = tmp_path / "ds"
    # tiny size limits force a new data/video file per episode: chunking is exercised
    with DatasetWriter.create(root, image_size=SIZE, data_files_size_in_mb=1e-6, video_files_size_in_mb=1e-6,
                              chunks_size=2) as w:
        w.add_episode(tiny_episodes[0])
        w.add_episode(tiny_episodes[1])
    with DatasetWriter.open(root) as w:
        w.add_episode(tiny_episodes[2])
    assert (root / "data/chunk-001/file-000.parquet").exists()  # file 0, file 1, then chunk 1
    assert (root / f"videos/{IMAGE_EGO}/chunk-001/file-000.mp4").exists()
    ds = OmegaDataset(root, views=None)
    for e in range(3):
        np.testing.assert_array_equal(ds.read_episode(e, [DEPTH_EXO])[DEPTH_EXO], tiny_episodes[e][DEPTH_EXO])
        np.testing.assert_array_equal(ds.read_episode(e, [ACTION])[ACTION], tiny_episodes[e][ACTION])


def test_dataloader_workers_match_single_process(tiny_dataset):
    ds = OmegaDataset(tiny_dataset, horizon=4, future_frames=2)
    b0 = list(make_dataloader(ds, batch_size=8, shuffle=False, num_workers=0))
    b2 = list(make_dataloader(ds, batch_size=8, shuffle=False, num_workers=2))
    assert len(b0) == len(b2) == -(-len(ds) // 8)
    for x, y in zip(b0, b2, strict=False):
        assert torch.equal(x[ACTION], y[ACTION]) and torch.equal(x[IMAGE_EGO], y[IMAGE_EGO])
        assert x["task"] == y["task"]


def test_max_frames_per_file_bounds_shared_files(tmp_path, tiny_episodes):
    root = tmp_path / "ds"
    with DatasetWriter.create(root, image_size=SIZE, max_frames_per_file=30) as w:
        for ep in tiny_episodes:  # 20, 24, 16 frames: 20 | 24 | 16 (24 + 16 > 30)
            w.add_episode(ep)
    meta = DatasetMeta.load(root)
    assert [e["data/file_index"] for e in meta.episodes] == [0, 1, 2]
    assert [e[f"videos/{IMAGE_EXO}/file_index"] for e in meta.episodes] == [0, 1, 2]
    assert all(e[f"videos/{IMAGE_EXO}/from_timestamp"] == 0.0 for e in meta.episodes)
    ds = OmegaDataset(root, views=(DEPTH_EXO,), horizon=3, future_frames=2)
    np.testing.assert_array_equal(ds[44][DEPTH_EXO].numpy().astype(np.uint16), tiny_episodes[2][DEPTH_EXO][0])


def test_episode_table_rolls_over(tmp_path, tiny_episodes, monkeypatch):
    from omega0.data import writer as writer_mod

    monkeypatch.setattr(writer_mod, "EPISODES_PER_FILE", 2)
    root = tmp_path / "ds"
    with DatasetWriter.create(root, image_size=SIZE, views=(IMAGE_EGO,)) as w:
        for ep in tiny_episodes:
            w.add_episode(ep)
    assert (root / "meta/episodes/chunk-000/file-001.parquet").exists()
    meta = DatasetMeta.load(root)
    assert [e["episode_index"] for e in meta.episodes] == [0, 1, 2]
    assert [e["meta/episodes/file_index"] for e in meta.episodes] == [0, 0, 1]
    assert OmegaDataset(root)[44]["episode_index"] == 2
