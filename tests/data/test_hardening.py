"""Issue 31 #3, #5, #7, #8: datasets whose metadata points outside themselves, values and types that
used to pass `data validate` silently, and `data stats` refusing what validate refuses."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from omega0.cli import main
from omega0.data.format import DatasetError, DatasetMeta
from omega0.data.keys import ACTION, IMAGE_EGO, STATE
from omega0.data.validate import validate_dataset

DATA = "data/chunk-000/file-000.parquet"


def _edit_info(root, **changes):
    path = root / "meta/info.json"
    info = json.loads(path.read_text())
    for k, v in changes.items():
        info[k] = v
    path.write_text(json.dumps(info))
    return info


def _set_column(root, key, array):
    path = root / DATA
    table = pq.read_table(path)
    i = table.column_names.index(key)
    pq.write_table(table.set_column(i, pa.field(key, array.type), array), path)


def _vectors(root, key):
    col = pq.read_table(root / DATA).column(key).combine_chunks()
    return col.flatten().to_numpy().reshape(len(col), col.type.list_size).copy()


def _errors(root, **kw):
    rep = validate_dataset(root, **kw)
    assert not rep.ok
    return [str(p) for p in rep.errors]


def _stats_refused(root, capsys, *expected):
    assert main(["data", "stats", str(root)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for text in expected:
        assert text in err, err


@pytest.mark.parametrize("field, template", [
    ("data_path", "../outside/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"),
    ("data_path", "/etc/passwd{chunk_index}{file_index}"),
    ("data_path", "data/../../x-{chunk_index}-{file_index}.parquet"),
    ("video_path", "../videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"),
])
def test_metadata_paths_outside_the_dataset_are_refused_by_every_tool(tiny_copy, capsys, field, template):
    """A `meta/info.json` whose data_path or video_path leaves the root was followed (even to
    /etc/passwd); validate said OK and stats wrote statistics from outside the dataset."""
    # a real copy outside, so that following the path would have "worked"
    outside = tiny_copy.parent / "outside"
    (outside / "chunk-000").mkdir(parents=True)
    (outside / "chunk-000/file-000.parquet").write_bytes((tiny_copy / DATA).read_bytes())
    _edit_info(tiny_copy, **{field: template})
    errors = _errors(tiny_copy)
    assert any("meta/info.json" in e and f"field {field!r}" in e and "dataset" in e for e in errors), errors
    with pytest.raises(DatasetError, match=f"info.json: field {field!r}"):
        DatasetMeta.load(tiny_copy)
    _stats_refused(tiny_copy, capsys, "info.json", field)
    from omega0.data.dataset import OmegaDataset

    with pytest.raises(DatasetError, match=field):
        OmegaDataset(tiny_copy)
    assert main(["data", "info", str(tiny_copy)]) == 2


def test_a_video_key_cannot_lead_outside_either(tiny_copy):
    info = json.loads((tiny_copy / "meta/info.json").read_text())
    info["features"]["../../evil"] = info["features"][IMAGE_EGO]
    (tiny_copy / "meta/info.json").write_text(json.dumps(info))
    assert any("video key '../../evil'" in e for e in _errors(tiny_copy, check_videos=False))


def test_a_deeply_nested_info_json_is_a_named_error(tiny_copy, capsys):
    (tiny_copy / "meta/info.json").write_text("[" * 100_000 + "]" * 100_000)
    errors = _errors(tiny_copy)
    assert errors == ["ERROR: meta/info.json: JSON nested too deeply to parse"]
    with pytest.raises(DatasetError, match="info.json: JSON nested too deeply"):
        DatasetMeta.load(tiny_copy)
    assert main(["data", "info", str(tiny_copy)]) == 2
    assert "nested too deeply" in capsys.readouterr().err


def test_a_nan_timestamp_is_an_error(tiny_copy, capsys):
    ts = pq.read_table(tiny_copy / DATA).column("timestamp").to_numpy().copy()
    ts[25] = np.nan  # episode 1, frame 5
    _set_column(tiny_copy, "timestamp", pa.array(ts.astype(np.float32)))
    assert any("episode 1, frame 5, field timestamp: NaN/inf timestamp" in e for e in _errors(tiny_copy))
    _stats_refused(tiny_copy, capsys, "timestamp")


@pytest.mark.parametrize("dtype, stored", [(np.float16, "halffloat"), (np.int64, "int64")])
def test_a_column_stored_in_another_dtype_than_declared_is_an_error(tiny_copy, capsys, dtype, stored):
    vals = _vectors(tiny_copy, STATE)
    arr = pa.FixedSizeListArray.from_arrays(pa.array(vals.reshape(-1).astype(dtype)), vals.shape[1])
    _set_column(tiny_copy, STATE, arr)
    want = f"{DATA}, field {STATE}: stored as {stored}, but info.json declares float32"
    assert any(want in e for e in _errors(tiny_copy)), _errors(tiny_copy)
    _stats_refused(tiny_copy, capsys, f"stored as {stored}")


def test_huge_latents_are_an_error_and_never_statistics(tiny_copy, capsys):
    """A latent of 1e38 passed validate, and stats wrote a mean of 1e38 with std 0."""
    vals = _vectors(tiny_copy, ACTION)
    vals[3, 0] = 1e38
    _set_column(tiny_copy, ACTION, pa.FixedSizeListArray.from_arrays(pa.array(vals.reshape(-1).astype(np.float32)),
                                                                      vals.shape[1]))
    errors = _errors(tiny_copy)
    assert any("episode 0, frame 3, field action[0]: value 1e+38 beyond +-1e+06" in e for e in errors), errors
    before = (tiny_copy / "meta/stats.json").read_bytes()
    _stats_refused(tiny_copy, capsys, "action[0]", "1e+38")
    assert (tiny_copy / "meta/stats.json").read_bytes() == before


@pytest.mark.parametrize("content, problem", [
    ("{not json", "invalid JSON"),
    ("[1, 2]", "must be a JSON object"),
    (json.dumps({STATE: {"mean": [0.0], "std": [1.0], "min": [0.0], "max": [1.0]}}), "'mean' has 1 values"),
    (json.dumps({ACTION: {"mean": [0.0] * 66, "std": [-1.0] * 66, "min": [0.0] * 66, "max": [1.0] * 66}}),
     "negative std"),
    (json.dumps({ACTION: {"mean": ["x"] * 66, "std": [1.0] * 66, "min": [0.0] * 66, "max": [1.0] * 66}}),
     "'mean'"),
    (json.dumps({ACTION: {"std": [1.0] * 66, "min": [0.0] * 66, "max": [1.0] * 66}}), "'mean' missing"),
])
def test_a_corrupt_stats_json_is_an_error(tiny_copy, content, problem):
    (tiny_copy / "meta/stats.json").write_text(content)
    errors = _errors(tiny_copy, check_videos=False)
    assert any(e.startswith("ERROR: meta/stats.json") and problem in e for e in errors), errors


def test_stats_refuses_a_video_of_another_size_than_declared(tiny_copy, capsys):
    """validate rejects frames of another size than info.json declares; stats wrote statistics from them."""
    info = json.loads((tiny_copy / "meta/info.json").read_text())
    info["features"][IMAGE_EGO]["shape"] = [48, 48, 3]
    (tiny_copy / "meta/info.json").write_text(json.dumps(info))
    assert any("frames are 32x32, info.json says 48x48" in e for e in _errors(tiny_copy))
    _stats_refused(tiny_copy, capsys, "frames are 32x32, info.json says 48x48")


def test_the_untouched_dataset_still_passes_and_gets_statistics(tiny_copy, capsys):
    assert validate_dataset(tiny_copy).ok
    assert main(["data", "stats", str(tiny_copy)]) == 0


def test_data_info_escapes_task_strings(tiny_copy, capsys):
    from omega0.data.format import TASKS_PATH, tasks_table

    tasks = DatasetMeta.load(tiny_copy).tasks
    evil = ["\x1b[2J\x1b]0;pwned\x07 wipe", "abc\u202edcba", "nul\x00here"] + tasks[3:]
    pq.write_table(tasks_table(evil), tiny_copy / TASKS_PATH)
    assert main(["data", "info", str(tiny_copy)]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\u202e" not in out and "\x00" not in out
    assert "\\x1b[2J" in out and "\\u202e" in out and "\\x00" in out


def test_sample_groups_must_not_be_negative(tiny_copy, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["data", "validate", str(tiny_copy), "--sample-groups", "-1"])
    assert exit_.value.code == 2 and "--sample-groups" in capsys.readouterr().err
