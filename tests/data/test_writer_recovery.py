"""A writer that stops mid-episode leaves every finished episode readable; the next open
reports and discards the partial one."""

import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from omega0.data import DatasetMeta, DatasetWriter, OmegaDataset
from omega0.data import writer as writer_mod
from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO
from omega0.data.validate import validate_dataset
from omega0.data.video import count_frames


class Crash(RuntimeError):
    pass


def _check_committed(root, episodes, n):
    meta = DatasetMeta.load(root)
    assert meta.num_episodes == n
    ds = OmegaDataset(root, views=None)
    assert len(ds) == sum(len(e[ACTION]) for e in episodes[:n])
    for e in range(n):
        got = ds.read_episode(e, [ACTION, DEPTH_EXO])
        np.testing.assert_array_equal(got[ACTION], episodes[e][ACTION])
        np.testing.assert_array_equal(got[DEPTH_EXO], episodes[e][DEPTH_EXO])
    ds[len(ds) - 1]  # last committed frame decodes


def _crash_during(monkeypatch, name, when=lambda *a, **k: True):
    real = getattr(writer_mod, name)

    def boom(*args, **kwargs):
        if when(*args, **kwargs):
            raise Crash(name)
        return real(*args, **kwargs)

    monkeypatch.setattr(writer_mod, name, boom)


@pytest.mark.parametrize(
    "stage",
    ["encode", "video_append", "info_commit"],
)
def test_crash_mid_episode_then_recover(tmp_path, tiny_episodes, monkeypatch, stage):
    root = tmp_path / "ds"
    w = DatasetWriter.create(root, image_size=(32, 32))
    w.add_episode(tiny_episodes[0])
    w.add_episode(tiny_episodes[1])
    if stage == "encode":
        _crash_during(monkeypatch, "encode_video", lambda path, frames, fps, depth=False, cfg=None: depth)
    elif stage == "video_append":  # the data parquet already holds the new rows
        _crash_during(monkeypatch, "append_video", lambda dst, *a: IMAGE_EGO not in str(dst))
    else:  # the episode table holds the new row; info.json not yet replaced
        _crash_during(monkeypatch, "atomic_write_json", lambda path, obj: path.name == "info.json")
    with pytest.raises(Crash):
        w.add_episode(tiny_episodes[2])
    monkeypatch.undo()
    del w  # the process "died": nothing is closed or finalized

    # readers see exactly the two finished episodes
    meta = DatasetMeta.load(root)
    assert meta.partial_episode == 2 and "episode 2" in meta.warnings[0]
    _check_committed(root, tiny_episodes, 2)
    rep = validate_dataset(root)
    assert rep.ok, rep.format()

    # the next open reports and discards the partial episode, then appends cleanly
    w = DatasetWriter.open(root)
    assert w.discarded_episode == 2
    assert not (root / "meta/.pending_episode.json").exists() and not (root / "meta/.staging").exists()
    n_rows = pq.read_metadata(root / "data/chunk-000/file-000.parquet").num_rows
    assert n_rows == 44
    assert count_frames(root / f"videos/{IMAGE_EGO}/chunk-000/file-000.mp4") == 44
    assert len(pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet")) == 2
    w.add_episode(tiny_episodes[2])
    w.close()
    _check_committed(root, tiny_episodes, 3)
    assert validate_dataset(root).ok


@pytest.mark.slow
def test_killed_process_leaves_finished_episodes(tmp_path):
    """A real crash: the writing process is killed (os._exit) in the middle of an episode."""
    root = tmp_path / "ds"
    script = f"""
import os, numpy as np
from omega0.data import DatasetWriter
from omega0.data import writer as wm
from omega0.data.synth import synth_episode
rng = np.random.default_rng(0)
w = DatasetWriter.create({str(root)!r}, image_size=(32, 32))
for _ in range(2):
    w.add_episode(synth_episode(rng, "g1_dex3", 12, (32, 32)))
real = wm.append_video
def die(dst, *a):
    if "observation.images.exo" in str(dst):
        os._exit(3)
    return real(dst, *a)
wm.append_video = die
w.add_episode(synth_episode(rng, "g1_dex3", 12, (32, 32)))
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    assert json.loads((root / "meta/.pending_episode.json").read_text())["episode_index"] == 2
    meta = DatasetMeta.load(root)
    assert meta.num_episodes == 2 and meta.partial_episode == 2
    assert len(OmegaDataset(root, views=None)) == 24
    w = DatasetWriter.open(root)
    assert w.discarded_episode == 2
    assert count_frames(root / f"videos/{IMAGE_EGO}/chunk-000/file-000.mp4") == 24
    assert validate_dataset(root).ok
