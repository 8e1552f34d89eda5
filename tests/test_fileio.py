"""atomic_write: a write that fails part-way leaves the old file as it was and no temporary file."""

import json

import pytest

from omega0.fileio import atomic_write, atomic_write_json


class Crash(RuntimeError):
    pass


def test_failed_write_keeps_old_file_and_leaves_no_temp(tmp_path):
    path = tmp_path / "state.json"
    atomic_write_json(path, {"step": 1})
    before = path.read_bytes()

    def half_written(tmp):
        tmp.write_text('{"step": 2, "trunc')  # a partial new file, then the writer dies
        raise Crash

    with pytest.raises(Crash):
        atomic_write(path, half_written)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]

    atomic_write_json(path, {"step": 2})  # a later write goes through
    assert json.loads(path.read_text()) == {"step": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]
