"""Issue 31, parquet damage (found by test_fuzz_dataset.py): nulls in episode_index, task_index or
observation.state, a missing episode_index column, and damaged bytes in meta/episodes or
meta/tasks.parquet raised a raw KeyError, TypeError, ValueError or UnicodeDecodeError out of
`validate_dataset` / `DatasetMeta.load`. Each is now a `DatasetError` (or a validation error) naming
the file, the episode where known, and the column; nothing on disk is changed."""

import hashlib

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from omega0.cli import main
from omega0.data import DatasetWriter
from omega0.data.dataset import OmegaDataset
from omega0.data.format import DatasetError, DatasetMeta
from omega0.data.synth import synth_episode
from omega0.data.validate import validate_dataset

DATA = "data/chunk-000/file-000.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"
TASKS = "meta/tasks.parquet"


def _null_rows(root, rel, key, rows=None):
    """Set column `key` of `rel` to null in `rows` (all rows when None), keeping its type."""
    path = root / rel
    table = pq.read_table(path)
    i = table.column_names.index(key)
    typ = table.schema.field(i).type
    values = table.column(key).to_pylist()
    new = pa.array([None if rows is None or j in rows else v for j, v in enumerate(values)], typ)
    pq.write_table(table.set_column(i, pa.field(key, typ), new), path)


def _errors(root):
    rep = validate_dataset(root, check_videos=False)
    assert not rep.ok
    return [str(p) for p in rep.errors]


def _one_line_cli_error(root, capsys, *expected):
    """`data validate` and `data info` refuse with the project's own error: no internal error, no traceback."""
    for cmd in ("validate", "info"):
        rc = main(["data", cmd, str(root), *(["--no-videos"] if cmd == "validate" else [])])
        out = capsys.readouterr()
        text = out.out + out.err
        assert rc in (1, 2), (cmd, rc, text)
        assert "internal error" not in text and "Traceback" not in text, (cmd, text)
        for e in expected:
            assert e in text, (cmd, text)


def _digest(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# ----------------------------------------------------------------------------- meta/episodes


def test_null_episode_index_in_the_episode_table_names_the_file_and_column(tiny_copy, capsys):
    _null_rows(tiny_copy, EPISODES, "episode_index", {1})
    with pytest.raises(DatasetError) as exc:
        DatasetMeta.load(tiny_copy)
    assert EPISODES in str(exc.value) and "'episode_index'" in str(exc.value) and "null" in str(exc.value)
    assert "row 1" in str(exc.value)  # the row, since its episode index is what is missing
    errors = _errors(tiny_copy)
    assert any(EPISODES in e and "field episode_index" in e and "null" in e for e in errors), errors
    _one_line_cli_error(tiny_copy, capsys, EPISODES, "episode_index")


def test_a_missing_episode_index_column_names_the_file_and_column(tiny_copy, capsys):
    path = tiny_copy / EPISODES
    table = pq.read_table(path)
    pq.write_table(table.remove_column(table.column_names.index("episode_index")), path)
    with pytest.raises(DatasetError, match=r"meta/episodes/chunk-000/file-000\.parquet: column 'episode_index' is "
                                           "missing"):
        DatasetMeta.load(tiny_copy)
    errors = _errors(tiny_copy)
    assert any(EPISODES in e and "field episode_index" in e and "missing" in e for e in errors), errors
    _one_line_cli_error(tiny_copy, capsys, "episode_index")


def test_a_null_in_another_episode_column_names_the_episode(tiny_copy):
    _null_rows(tiny_copy, EPISODES, "length", {2})
    with pytest.raises(DatasetError, match=r"file-000\.parquet: episode 2: column 'length' is null"):
        DatasetMeta.load(tiny_copy)
    errors = _errors(tiny_copy)
    assert any(EPISODES in e and "episode 2" in e and "field length" in e and "null" in e for e in errors), errors


@pytest.mark.parametrize("key, array", [
    ("length", pa.array(["20", "24", "16"])),  # was summed by `data info`: "int + str"
    ("tasks", pa.array([1.0, 2.0, 3.0])),  # was "float is not subscriptable"
    ("stages/completed", pa.array([1, 2, 3])),  # was "int is not iterable"
])
def test_a_mistyped_episode_column_is_refused_naming_it(tiny_copy, key, array):
    path = tiny_copy / EPISODES
    table = pq.read_table(path)
    i = table.column_names.index(key)
    pq.write_table(table.set_column(i, pa.field(key, array.type), array), path)
    with pytest.raises(DatasetError, match=f"file-000.parquet: column '{key}' has type"):
        DatasetMeta.load(tiny_copy)
    assert any(EPISODES in e and f"field {key}" in e for e in _errors(tiny_copy))


def test_a_damaged_column_name_in_the_episode_table_is_an_unreadable_file(tiny_copy, capsys):
    """A flipped byte in a column name (in the file's footer) was a raw UnicodeDecodeError."""
    path = tiny_copy / EPISODES
    blob = bytearray(path.read_bytes())
    name = b"dataset_to_index"
    hits = [i for i in range(len(blob)) if blob.startswith(name, i)]
    assert hits
    for i in hits:
        blob[i + 3] = 0xFF
    path.write_bytes(bytes(blob))
    with pytest.raises(DatasetError, match=r"file-000\.parquet: unreadable parquet file .*UTF-8"):
        DatasetMeta.load(tiny_copy)
    assert any(EPISODES in e and "unreadable" in e for e in _errors(tiny_copy))
    _one_line_cli_error(tiny_copy, capsys, EPISODES)


# ----------------------------------------------------------------------------- meta/tasks.parquet


@pytest.mark.parametrize("key", ["task_index", "__index_level_0__"])
def test_a_null_in_tasks_parquet_names_the_file_and_column(tiny_copy, capsys, key):
    _null_rows(tiny_copy, TASKS, key, {1})
    column = "'task_index'" if key == "task_index" else "task (the pandas index __index_level_0__)"
    with pytest.raises(DatasetError, match=rf"meta/tasks\.parquet: column {column.replace('(', '.').replace(')', '.')}"
                                           r" is null in row 1"):
        DatasetMeta.load(tiny_copy)
    errors = _errors(tiny_copy)
    assert any(TASKS in e and column in e and "null" in e for e in errors), errors
    # no follow-up error that blames info.json's total_tasks for a file that could not be read
    assert not any("total_tasks" in e for e in errors), errors
    _one_line_cli_error(tiny_copy, capsys, TASKS)


def test_task_strings_that_are_not_utf8_are_an_unreadable_file(tiny_copy, capsys):
    """Invalid UTF-8 inside a task string was a raw UnicodeDecodeError when the tasks were listed."""
    path = tiny_copy / TASKS
    table = pq.read_table(path)
    texts = [t.encode() for t in table.column("__index_level_0__").to_pylist()]
    texts[1] = b"pick \xce"  # cut in the middle of a 2-byte character
    offsets = np.cumsum([0] + [len(t) for t in texts]).astype(np.int64)
    bad = pa.Array.from_buffers(pa.large_string(), len(texts), [None, pa.py_buffer(offsets.tobytes()),
                                                                 pa.py_buffer(b"".join(texts))])
    i = table.column_names.index("__index_level_0__")
    pq.write_table(table.set_column(i, table.schema.field(i), bad), path, compression="none")
    with pytest.raises(DatasetError, match=r"meta/tasks\.parquet: unreadable parquet file"):
        DatasetMeta.load(tiny_copy)
    assert any(TASKS in e and "unreadable" in e for e in _errors(tiny_copy))
    _one_line_cli_error(tiny_copy, capsys, TASKS)


def test_a_task_index_listed_twice_is_refused_and_the_writer_changes_nothing(tiny_copy):
    """Duplicated task indices used to leave "" for the missing task: the next writer would then
    rewrite tasks.parquet without it. Now nothing reads it, and nothing on disk is changed."""
    path = tiny_copy / TASKS
    table = pq.read_table(path)
    i = table.column_names.index("task_index")
    pq.write_table(table.set_column(i, table.schema.field(i), pa.array([0, 0, 2], pa.int64())), path)
    before = _digest(tiny_copy)
    with pytest.raises(DatasetError, match=r"meta/tasks\.parquet: column 'task_index': task_index 0 appears twice"):
        DatasetMeta.load(tiny_copy)
    with pytest.raises(DatasetError, match="appears twice"):
        with DatasetWriter.open(tiny_copy) as w:
            w.add_episode(synth_episode(np.random.default_rng(0), "g1_dex3", 8, (32, 32), task_id=7))
    assert any(TASKS in e and "appears twice" in e for e in _errors(tiny_copy))
    assert _digest(tiny_copy) == before


def test_validate_keeps_every_problem_of_several_damaged_tables(tiny_copy):
    """A damaged tasks.parquet and a damaged episode table: both reported, neither lost to the other."""
    _null_rows(tiny_copy, TASKS, "task_index", {0})
    _null_rows(tiny_copy, EPISODES, "dataset_to_index", {0})
    _null_rows(tiny_copy, EPISODES, "episode_index", {2})
    errors = _errors(tiny_copy)
    assert any(TASKS in e and "task_index" in e for e in errors), errors
    assert any(EPISODES in e and "episode 0" in e and "field dataset_to_index" in e for e in errors), errors
    assert any(EPISODES in e and "field episode_index" in e and "row 2" in e for e in errors), errors


# ----------------------------------------------------------------------------- data files


def test_null_episode_index_in_a_data_file_is_reported_not_cast_to_garbage(tiny_copy):
    """Null rows were cast to int64 (-9.2e18) and then counted as an unknown episode."""
    _null_rows(tiny_copy, DATA, "episode_index", {3, 4})
    errors = _errors(tiny_copy)
    assert any(DATA in e and "field episode_index" in e and "null in rows 3-4" in e for e in errors), errors
    assert not any("-92233" in e for e in errors), errors
    with pytest.raises(DatasetError, match=r"file-000\.parquet: column 'episode_index' is null in 2 of 60 rows"):
        OmegaDataset(tiny_copy, views=())


def test_null_task_index_in_a_data_file_names_episode_and_frame(tiny_copy):
    _null_rows(tiny_copy, DATA, "task_index", {25})  # episode 1 starts at row 20
    errors = _errors(tiny_copy)
    assert any(DATA in e and "episode 1, frame 5, field task_index: null" in e for e in errors), errors
    with pytest.raises(DatasetError, match=r"file-000\.parquet: column 'task_index' is null in 1 of 60 rows "
                                           r"\(episode 1\)"):
        OmegaDataset(tiny_copy, views=())


@pytest.mark.parametrize("rows, expected", [
    ({21, 22}, ["episode 1, frames 1-2, field observation.state: null"]),
    (None, [f"episode {e}, frames 0-{n - 1}, field observation.state: null" for e, n in enumerate((20, 24, 16))]),
])
def test_null_observation_state_rows_name_episode_and_frames(tiny_copy, capsys, rows, expected):
    """A fixed-size list column with null rows was a raw ValueError (reshape) in validate."""
    _null_rows(tiny_copy, DATA, "observation.state", rows)
    errors = _errors(tiny_copy)
    for text in expected:
        assert any(DATA in e and text in e for e in errors), (text, errors)
    with pytest.raises(DatasetError, match=r"file-000\.parquet: column 'observation.state' is null"):
        OmegaDataset(tiny_copy, views=())
    assert main(["data", "stats", str(tiny_copy)]) == 2
    err = capsys.readouterr().err
    assert "observation.state" in err and "Traceback" not in err and "internal error" not in err, err


def test_an_undamaged_dataset_still_validates(tiny_copy):
    rep = validate_dataset(tiny_copy, check_videos=False)
    assert rep.ok, rep.format()
    assert rep.checked_episodes == 3 and rep.checked_frames == 60
