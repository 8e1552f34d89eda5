"""`validate` catches each kind of damage, naming episode, frame and field."""

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from omega0.cli import main
from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, STATE
from omega0.data.validate import validate_dataset

DATA = "data/chunk-000/file-000.parquet"


def _rewrite_column(root, key, fn):
    path = root / DATA
    table = pq.read_table(path)
    col = table.column(key).combine_chunks()
    new = fn(col)
    i = table.column_names.index(key)
    pq.write_table(table.set_column(i, pa.field(key, new.type), new), path)


def _vec_fn(dim, edit):
    def fn(col):
        vals = col.flatten().to_numpy().reshape(len(col), dim).copy()
        edit(vals)
        return pa.FixedSizeListArray.from_arrays(pa.array(vals.reshape(-1).astype(np.float32)), dim)

    return fn


def _errors(rep):
    return [str(p) for p in rep.errors]


def test_clean_dataset_passes(tiny_copy):
    rep = validate_dataset(tiny_copy)
    assert rep.ok, rep.format()
    assert rep.checked_episodes == 3 and rep.checked_frames == 60
    assert main(["data", "validate", str(tiny_copy)]) == 0
    assert main(["data", "validate", "--decode", str(tiny_copy)]) == 0


def test_wrong_action_dimension(tiny_copy):
    def drop_last(col):
        vals = col.flatten().to_numpy().reshape(len(col), 66)[:, :65]
        return pa.FixedSizeListArray.from_arrays(pa.array(vals.reshape(-1).copy()), 65)

    _rewrite_column(tiny_copy, ACTION, drop_last)
    rep = validate_dataset(tiny_copy)
    assert not rep.ok
    assert any("field action" in e and "65 values per frame, expected 66" in e for e in _errors(rep)), rep.format()
    assert main(["data", "validate", str(tiny_copy)]) == 1


def test_wrong_action_dimension_in_some_rows(tiny_copy):
    def ragged(col):
        rows = col.to_pylist()
        rows[25] = rows[25][:60]  # episode 1, frame 5
        return pa.array(rows, pa.list_(pa.float32()))

    _rewrite_column(tiny_copy, ACTION, ragged)
    errs = _errors(validate_dataset(tiny_copy))
    assert any("episode 1" in e and "frame 5" in e and "[60] values per frame, expected 66" in e for e in errs), errs


def test_nan(tiny_copy):
    def put_nan(v):
        v[21, 7] = np.nan  # episode 1, frame 1

    _rewrite_column(tiny_copy, STATE, _vec_fn(49, put_nan))
    errs = _errors(validate_dataset(tiny_copy))
    assert len(errs) == 1, errs
    assert "episode 1" in errs[0] and "frame 1" in errs[0] and "observation.state[7]" in errs[0] and "NaN" in errs[0]


def test_hand_command_out_of_range(tiny_copy):
    def too_big(v):
        v[3, 64] = 1.5  # episode 0, frame 3, left hand
        v[50, 65] = -0.2  # episode 2, frame 6, right hand

    _rewrite_column(tiny_copy, ACTION, _vec_fn(66, too_big))
    errs = _errors(validate_dataset(tiny_copy))
    assert any("episode 0" in e and "frame 3" in e and "action[64]" in e and "1.5" in e for e in errs), errs
    assert any("episode 2" in e and "frame 6" in e and "action[65]" in e for e in errs), errs
    assert len(errs) == 2


def test_missing_video_frame(tiny_copy):
    path = tiny_copy / f"videos/{IMAGE_EGO}/chunk-000/file-000.mp4"
    tmp = path.with_suffix(".tmp.mp4")
    drop = 30  # global frame 30 = episode 1, frame 10
    with av.open(str(path)) as src, av.open(str(tmp), "w", format="mp4") as out:
        s = src.streams.video[0]
        o = out.add_stream_from_template(s, opaque=True)
        for i, p in enumerate(q for q in src.demux(s) if q.pts is not None):
            if i == drop:
                continue
            p.stream = o
            out.mux(p)
    tmp.replace(path)
    for decode in (False, True):
        errs = _errors(validate_dataset(tiny_copy, decode=decode))
        assert len(errs) == 1, errs
        assert ("episode 1" in errs[0] and "frame 10" in errs[0] and IMAGE_EGO in errs[0]
                and "1 of 24 frames missing" in errs[0])


def test_timestamp_gap(tiny_copy):
    def gap(col):
        ts = col.to_numpy().copy()
        ts[48:64] += 0.1  # episode 2 from frame 4 on: a 100 ms hole
        return pa.array(ts)

    _rewrite_column(tiny_copy, "timestamp", gap)
    errs = _errors(validate_dataset(tiny_copy))
    assert len(errs) == 1, errs
    assert "episode 2" in errs[0] and "frame 4" in errs[0] and "timestamp" in errs[0]


def test_truncated_parquet(tiny_copy):
    path = tiny_copy / DATA
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    rep = validate_dataset(tiny_copy)  # reported, not raised
    errs = _errors(rep)
    assert any(DATA in e and "unreadable parquet" in e and "[0, 1, 2]" in e for e in errs), errs
    assert main(["data", "validate", str(tiny_copy)]) == 1


def test_every_problem_is_reported_together(tiny_copy):
    def both(v):
        v[2, 1] = np.inf
        v[40, 64] = 2.0

    _rewrite_column(tiny_copy, ACTION, _vec_fn(66, both))
    (tiny_copy / f"videos/{DEPTH_EXO}/chunk-000/file-000.mp4").unlink()
    errs = _errors(validate_dataset(tiny_copy))
    assert any("inf" in e and "action[1]" in e for e in errs)
    assert any("action[64]" in e and "episode 1" in e for e in errs)
    assert any("video file missing" in e and DEPTH_EXO in e for e in errs)


def test_not_a_dataset(tmp_path):
    rep = validate_dataset(tmp_path)
    assert not rep.ok and "info.json" in str(rep.errors[0])


def _overwrite_mid_file(path, n=2000):
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + n] = np.random.default_rng(0).integers(0, 256, n, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))


def test_default_validation_decodes_a_sample_and_catches_a_corrupt_video(tiny_copy, capsys):
    path = tiny_copy / f"videos/{IMAGE_EGO}/chunk-000/file-000.mp4"
    _overwrite_mid_file(path)  # the packet index still reads: only decoding finds it
    assert validate_dataset(tiny_copy, sample_groups=0).ok
    rep = validate_dataset(tiny_copy)
    errs = _errors(rep)
    assert len(errs) == 1 and "does not decode" in errs[0], errs
    assert f"videos/{IMAGE_EGO}/chunk-000/file-000.mp4, episode 1, frames" in errs[0] and IMAGE_EGO in errs[0]
    assert rep.video_check.startswith("24 of 90 keyframe groups decoded (up to 8 per file")
    assert main(["data", "validate", str(tiny_copy)]) == 1
    assert "keyframe groups decoded" in capsys.readouterr().out


def test_loader_names_file_episode_and_frame_of_a_corrupt_video(tiny_copy):
    import pytest

    from omega0.data.dataset import OmegaDataset
    from omega0.data.format import DatasetError

    path = tiny_copy / f"videos/{IMAGE_EGO}/chunk-000/file-000.mp4"
    _overwrite_mid_file(path)
    ds = OmegaDataset(tiny_copy, views=(IMAGE_EGO,), load_future=False)
    with pytest.raises(DatasetError, match=rf"{path}: episode 1, frames? \d+(-\d+)?, view {IMAGE_EGO}: the video does "
                                           r"not decode"):
        for e in range(ds.meta.num_episodes):
            ds.read_episode(e, [IMAGE_EGO])
