"""`omega0 data stats` refuses data that would give NaN/inf or partial statistics."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from omega0.cli import main
from omega0.data.keys import ACTION, STATE

DATA = "data/chunk-000/file-000.parquet"


def _edit_vector(root, key, row, dim, value):
    path = root / DATA
    table = pq.read_table(path)
    col = table.column(key).combine_chunks()
    width = col.type.list_size
    vals = col.flatten().to_numpy().reshape(len(col), width).copy()
    vals[row, dim] = value
    new = pa.FixedSizeListArray.from_arrays(pa.array(vals.reshape(-1).astype(np.float32)), width)
    i = table.column_names.index(key)
    pq.write_table(table.set_column(i, pa.field(key, new.type), new), path)


def _stats_fails(root, capsys, *expected):
    before = (root / "meta/stats.json").read_bytes()
    assert main(["data", "stats", str(root)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for text in expected:
        assert text in err, err
    assert (root / "meta/stats.json").read_bytes() == before  # nothing written


def test_nan_in_an_action_is_refused_naming_episode_frame_and_field(tiny_copy, capsys):
    _edit_vector(tiny_copy, ACTION, 25, 3, np.nan)  # global row 25 = episode 1, frame 5
    _stats_fails(tiny_copy, capsys, DATA, "episode 1, frame 5, field action[3]: NaN value")


def test_inf_in_a_state_is_refused(tiny_copy, capsys):
    _edit_vector(tiny_copy, STATE, 2, 0, np.inf)
    _stats_fails(tiny_copy, capsys, "episode 0, frame 2, field observation.state[0]: inf value")


def test_missing_rows_are_refused(tiny_copy, capsys):
    path = tiny_copy / DATA
    table = pq.read_table(path)
    keep = np.ones(len(table), bool)
    keep[44:50] = False  # episode 2 (frames 0..15 at rows 44..59) loses 6 frames
    pq.write_table(table.filter(pa.array(keep)), path)
    _stats_fails(tiny_copy, capsys, "episode 2: the data files hold 10 of its 16 frames")
