"""Malformed meta/info.json values: one clear line naming the file and the field, a non-zero
exit from every `omega0 data` command, and a DatasetError from the loader (never a traceback)."""

import json

import pytest

from omega0.cli import main
from omega0.data.dataset import OmegaDataset
from omega0.data.format import DatasetError, DatasetMeta


def _edit(info, key, value):
    info = dict(info)
    info[key] = value
    return info


def _shape(info):
    info = json.loads(json.dumps(info))
    info["features"]["observation.state"]["shape"] = ["forty-nine"]
    return info


CASES = {
    "json list": (lambda info: [info], "must be a JSON object"),
    "non-numeric shape": (_shape, "field 'features.observation.state.shape'"),
    "total_episodes string": (lambda info: _edit(info, "total_episodes", "three"), "field 'total_episodes'"),
    "unknown placeholder": (lambda info: _edit(info, "data_path", "data/{chunk}/{file_index}.parquet"),
                            "field 'data_path'"),
    "fps zero": (lambda info: _edit(info, "fps", 0), "field 'fps': must be a positive number, got 0"),
    "unknown embodiment": (lambda info: _edit(info, "embodiment", "g9_robot"),
                           "field 'embodiment': unknown embodiment"),
}


@pytest.fixture(params=sorted(CASES))
def bad_info(request, tiny_copy):
    edit, problem = CASES[request.param]
    path = tiny_copy / "meta/info.json"
    path.write_text(json.dumps(edit(json.loads(path.read_text()))))
    return tiny_copy, problem


def test_every_data_command_names_the_file_and_field(bad_info, capsys):
    root, problem = bad_info
    for cmd in (["validate"], ["info"], ["stats"]):
        assert main(["data", *cmd, str(root)]) != 0, cmd
        out = capsys.readouterr()
        text = out.out + out.err
        assert "Traceback" not in text and "meta/info.json" in text and problem in text, (cmd, text)
        if cmd != ["validate"]:
            assert len(out.err.strip().splitlines()) == 1, out.err


def test_loading_raises_a_dataset_error_naming_the_file_and_field(bad_info):
    root, problem = bad_info
    for load in (DatasetMeta.load, OmegaDataset):
        with pytest.raises(DatasetError, match="meta/info.json") as err:
            load(root)
        assert problem in str(err.value)
