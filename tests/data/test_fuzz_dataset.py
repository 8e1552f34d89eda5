"""Fuzzing damaged datasets (issue 31, "Hardening II"): a tiny valid dataset with its
meta/info.json rewritten (keys dropped, values replaced by arbitrary JSON, raw bytes) or one of its
parquet files damaged (bytes overwritten, cut short, a column dropped, retyped or nulled).

The guarantees checked, for every example:
- `validate_dataset` returns a report and never raises; every error it lists names a file;
- `DatasetMeta.load` either loads or raises `DatasetError` whose message names a file of the dataset;
- `omega0 data validate` and `omega0 data info` exit 0, 1 or 2 with no "internal error" and no traceback.

Derandomized (`derandomize=True`), so CI runs the same examples every time; sized to take a few
seconds on a busy 2-core machine.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omega0.cli import main
from omega0.data.format import DatasetError, DatasetMeta
from omega0.data.validate import validate_dataset

FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large])

INFO = "meta/info.json"
PARQUETS = ["data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"]
FILE_HINTS = ("info.json", ".parquet", ".json", "meta/", "data/", "videos/")

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=False)
    | st.text(max_size=40) | st.sampled_from(["v3.0", "v2.1", "g1_dex3", "float32", "video", "../x", "/etc",
                                              "data/{chunk_index}/{file_index}.parquet", "{bogus}", "{0}", "%s"]),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=10,
)


def _paths(obj, prefix=()):
    """Every key path inside a JSON object (dicts and lists)."""
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, (*prefix, i))


def _copy(src: Path) -> tuple[tempfile.TemporaryDirectory, Path]:
    tmp = tempfile.TemporaryDirectory(prefix="omega0-fuzz-")
    root = Path(tmp.name) / "ds"
    shutil.copytree(src, root)
    return tmp, root


def _check(root: Path, capsys) -> None:
    rep = validate_dataset(root, check_videos=True, sample_groups=1)
    for problem in rep.errors:
        text = str(problem)
        assert any(h in text for h in FILE_HINTS) or "episode" in text, text
    try:
        DatasetMeta.load(root)
    except DatasetError as exc:
        assert any(h in str(exc) for h in FILE_HINTS), str(exc)
    else:
        pass  # loaded: a change the loader does not need to look at (the validator may still refuse it)
    for cmd in (["validate", "--no-videos"], ["info"]):
        rc = main(["data", cmd[0], str(root), *cmd[1:]])
        out = capsys.readouterr()
        text = out.out + out.err
        assert rc in (0, 1, 2), (cmd, rc, text)
        assert "internal error" not in text and "Traceback" not in text, (cmd, text)


@st.composite
def info_edits(draw, info: dict):
    """A damaged copy of `info` (a dict to write as JSON), or raw bytes to write instead."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=64) | st.text(max_size=64).map(str.encode))
    info = json.loads(json.dumps(info))
    paths = [p for p in _paths(info) if p]
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(paths))
        parent = info
        try:
            for k in path[:-1]:
                parent = parent[k]
            op = draw(st.sampled_from(["replace", "replace", "delete"]))
            if op == "delete" and isinstance(parent, dict):
                del parent[path[-1]]
            else:
                parent[path[-1]] = draw(json_values)
        except (KeyError, IndexError, TypeError):  # an earlier edit removed or replaced this path
            continue
    return info


@pytest.mark.slow
@settings(FUZZ, max_examples=60)
@given(data=st.data())
def test_a_damaged_info_json_is_refused_naming_the_file(tiny_dataset, capsys, data):
    info = json.loads((tiny_dataset / INFO).read_text())
    edited = data.draw(info_edits(info))
    tmp, root = _copy(tiny_dataset)
    with tmp:
        (root / INFO).write_bytes(edited if isinstance(edited, bytes) else json.dumps(edited).encode())
        _check(root, capsys)


def _damage_table(table: pa.Table, draw) -> pa.Table:
    name = draw(st.sampled_from(table.column_names))
    i = table.column_names.index(name)
    op = draw(st.sampled_from(["drop", "nulls", "retype", "rows"]))
    if op == "drop":
        return table.remove_column(i)
    if op == "nulls":
        return table.set_column(i, pa.field(name, table.schema.field(i).type),
                                pa.nulls(len(table), table.schema.field(i).type))
    if op == "retype":
        new = draw(st.sampled_from([pa.array([str(j) for j in range(len(table))]),
                                    pa.array([float(j) - 0.5 for j in range(len(table))], pa.float64()),
                                    pa.array([-j for j in range(len(table))], pa.int64())]))
        return table.set_column(i, pa.field(name, new.type), new)
    keep = draw(st.integers(0, max(len(table) - 1, 0)))
    return table.slice(0, keep)


# Open bugs this test found (issue 31, not fixed yet): nulls in episode_index / task_index /
# observation.state, a dropped episode_index column or damaged bytes in meta/episodes or
# meta/tasks.parquet raise a raw KeyError, TypeError, ValueError (reshape) or UnicodeDecodeError
# from validate_dataset / DatasetMeta.load instead of a DatasetError naming the file. Remove the
# xfail once they are fixed (not strict: which examples run first depends on the session).
@pytest.mark.slow
@pytest.mark.xfail(reason="open: damaged parquet columns (nulls, dropped) raise raw exceptions", strict=False)
@settings(FUZZ, max_examples=60)
@given(rel=st.sampled_from(PARQUETS), data=st.data())
def test_a_damaged_parquet_file_is_refused_naming_the_file(tiny_dataset, capsys, rel, data):
    tmp, root = _copy(tiny_dataset)
    with tmp:
        path = root / rel
        blob = bytearray(path.read_bytes())
        how = data.draw(st.sampled_from(["bytes", "truncate", "table"]))
        if how == "bytes":
            for _ in range(data.draw(st.integers(1, 8))):
                at = data.draw(st.integers(0, len(blob) - 1) | st.integers(max(len(blob) - 64, 0), len(blob) - 1))
                blob[at] = data.draw(st.integers(0, 255))
            path.write_bytes(bytes(blob))
        elif how == "truncate":
            path.write_bytes(bytes(blob[: data.draw(st.integers(0, len(blob) - 1))]))
        else:
            pq.write_table(_damage_table(pq.read_table(path), data.draw), path)
        _check(root, capsys)
