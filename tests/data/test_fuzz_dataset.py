"""Fuzzing damaged datasets (issue 31, "Hardening II"): a tiny valid dataset with its
meta/info.json rewritten (keys dropped, values replaced by arbitrary JSON, raw bytes) or one of its
parquet files damaged (bytes overwritten, cut short, a byte of a column name or string value
overwritten, a column dropped, retyped or nulled).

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
from hypothesis import HealthCheck, example, given, settings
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


# Columns a reader depends on, drawn as often as any column at all (the episode table has 133
# columns; drawing uniformly, 60 examples almost never reached its episode_index).
KEY_COLUMNS = ["episode_index", "task_index", "frame_index", "index", "timestamp", "observation.state", "action",
               "length", "tasks", "dataset_from_index", "dataset_to_index", "data/chunk_index", "stages/names",
               "stages/completed", "__index_level_0__"]
RETYPES = {
    "string": lambda n: pa.array([str(j) for j in range(n)]),
    "float64": lambda n: pa.array([float(j) - 0.5 for j in range(n)], pa.float64()),
    "negative": lambda n: pa.array([-j for j in range(n)], pa.int64()),
}

parquet_damages = st.one_of(
    # ("bytes", ((offset, value), ...)): offset >= 0 from the start, < 0 from the end (the footer), modulo the size
    st.tuples(st.just("bytes"), st.lists(st.tuples(st.integers(0, 2**20) | st.integers(-64, -1), st.integers(0, 255)),
                                         min_size=1, max_size=8).map(tuple)),
    # ("truncate", n): keep n % size bytes
    st.tuples(st.just("truncate"), st.integers(0, 2**20)),
    # ("table", column, op, arg): column a name (another one of the file where it has none such) or an index
    st.tuples(st.just("table"), st.sampled_from(KEY_COLUMNS) | st.integers(0, 255),
              st.sampled_from(["drop", "nulls", "retype", "rows"]),
              st.sampled_from(sorted(RETYPES)) | st.integers(0, 99)),
    # ("text", which, at, value): one byte of a column name or string value, wherever the (uncompressed) file holds it
    st.tuples(st.just("text"), st.integers(0, 255), st.integers(0, 63), st.integers(128, 255)),
)


def _column(table: pa.Table, column) -> str:
    names = table.column_names
    if isinstance(column, str):
        return column if column in names else names[len(column) % len(names)]
    return names[column % len(names)]


def _damage_table(table: pa.Table, column, op: str, arg) -> pa.Table:
    name = _column(table, column)
    i = table.column_names.index(name)
    typ = table.schema.field(i).type
    if op == "drop":
        return table.remove_column(i)
    if op == "nulls":  # all rows, or (arg an integer) every arg % 3 + 1-th row from row arg % len
        if isinstance(arg, int) and len(table):
            step, first = arg % 3 + 1, arg % len(table)
            values = table.column(name).to_pylist()
            new = pa.array([None if j >= first and (j - first) % step == 0 else v for j, v in enumerate(values)], typ)
        else:
            new = pa.nulls(len(table), typ)
        return table.set_column(i, pa.field(name, typ), new)
    if op == "retype":  # arg: a RETYPES name or an index into them
        new = RETYPES[arg if isinstance(arg, str) else sorted(RETYPES)[arg % len(RETYPES)]](len(table))
        return table.set_column(i, pa.field(name, new.type), new)
    return table.slice(0, (arg if isinstance(arg, int) else 0) % max(len(table), 1))  # "rows": the first arg kept


def _damage_text(blob: bytearray, table: pa.Table, which, at: int, value: int) -> None:
    texts = list(table.column_names)
    for col in table.columns:
        flat = col.combine_chunks()
        while pa.types.is_list(flat.type) or pa.types.is_large_list(flat.type):
            flat = flat.flatten()
        if pa.types.is_string(flat.type) or pa.types.is_large_string(flat.type):
            texts.extend(t for t in flat.to_pylist() if t)
    text = (which if isinstance(which, str) else texts[which % len(texts)]).encode()
    hits = [i for i in range(len(blob)) if blob.startswith(text, i)]
    for i in hits:
        blob[i + at % len(text)] = value


def _damage_file(path: Path, damage: tuple) -> None:
    blob = bytearray(path.read_bytes())
    how = damage[0]
    if how == "bytes":
        for at, value in damage[1]:
            blob[at % len(blob)] = value
    elif how == "truncate":
        blob = blob[: damage[1] % len(blob)]
    elif how == "table":
        pq.write_table(_damage_table(pq.read_table(path), *damage[1:]), path)
        return
    else:  # rewritten uncompressed first (as another tool may write it), so that string values are stored as text
        table = pq.read_table(path)
        pq.write_table(table, path, compression="none")
        blob = bytearray(path.read_bytes())
        _damage_text(blob, table, *damage[1:])
    path.write_bytes(bytes(blob))


DATA, EPISODES, TASKS = PARQUETS


# The explicit examples are the faults this test found first (issue 31): nulls in episode_index /
# task_index / observation.state, a dropped episode_index column and damaged bytes in meta/episodes
# or meta/tasks.parquet raised a raw KeyError, TypeError, ValueError or UnicodeDecodeError; each also
# has a focused test in test_damaged_parquet.py. They run first, on every run.
@pytest.mark.slow
@settings(FUZZ, max_examples=60)
@given(rel=st.sampled_from(PARQUETS), damage=parquet_damages)
@example(rel=DATA, damage=("table", "episode_index", "nulls", 3))
@example(rel=DATA, damage=("table", "task_index", "nulls", 25))
@example(rel=DATA, damage=("table", "observation.state", "nulls", 21))
@example(rel=DATA, damage=("table", "observation.state", "nulls", "all"))
@example(rel=EPISODES, damage=("table", "episode_index", "nulls", 1))
@example(rel=EPISODES, damage=("table", "episode_index", "drop", 0))
@example(rel=EPISODES, damage=("table", "length", "retype", "string"))
@example(rel=EPISODES, damage=("table", "stages/completed", "drop", 0))
@example(rel=EPISODES, damage=("text", "dataset_to_index", 3, 0xFF))
@example(rel=TASKS, damage=("table", "task_index", "nulls", 0))
@example(rel=TASKS, damage=("table", "task_index", "retype", "string"))
@example(rel=TASKS, damage=("text", "open the fridge door", 7, 0xCE))
def test_a_damaged_parquet_file_is_refused_naming_the_file(tiny_dataset, capsys, rel, damage):
    tmp, root = _copy(tiny_dataset)
    with tmp:
        _damage_file(root / rel, damage)
        _check(root, capsys)
