import json

import pytest

from omega0.cli import main
from omega0.data import DatasetMeta, NormStats


def test_synth_validate_stats_info(tmp_path, capsys):
    out = tmp_path / "syn"
    assert main(["data", "synth", "--out", str(out), "--episodes", "2", "--frames", "12", "--image-size", "32", "32",
                 "--embodiment", "g1_inspire", "--seed", "3"]) == 0
    assert "wrote 2 episodes" in capsys.readouterr().out
    meta = DatasetMeta.load(out)
    assert meta.embodiment.name == "g1_inspire" and meta.num_episodes == 2 and meta.has_smpl
    assert all(e["stages"] and len(e["stages"]["names"]) == len(e["stages"]["completed"]) for e in meta.episodes)
    assert main(["data", "validate", str(out)]) == 0
    assert "OK:" in capsys.readouterr().out
    (out / "meta/stats.json").unlink()
    ns_path = tmp_path / "ns.json"
    assert main(["data", "stats", str(out), "--norm-stats", str(ns_path)]) == 0
    printed = capsys.readouterr().out
    assert str(out / "meta/stats.json") in printed and (out / "meta/stats.json").exists()
    assert NormStats.load(ns_path).embodiment == "g1_inspire"
    assert main(["data", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 2 and info["embodiment"] == "g1_inspire" and len(info["views"]) == 3
    assert main(["data", "info", str(out)]) == 0
    assert "g1_inspire" in capsys.readouterr().out


def test_synth_views_subset_and_bad_input(tmp_path, capsys):
    out = tmp_path / "ego"
    assert main(["data", "synth", "--out", str(out), "--episodes", "1", "--frames", "8", "--image-size", "16", "16",
                 "--views", "ego", "--no-smpl", "--fixed-length"]) == 0
    meta = DatasetMeta.load(out)
    assert meta.views == ("observation.images.ego",) and not meta.has_smpl and meta.num_frames == 8
    assert main(["data", "synth", "--out", str(tmp_path / "x"), "--episodes", "1", "--views", "side"]) == 2
    assert "unknown views" in capsys.readouterr().err
    assert main(["data", "synth", "--out", str(out), "--episodes", "1"]) == 2  # exists already
    assert main(["data", "info", str(tmp_path / "nothing")]) == 2  # a user error (issue 15 #9)


@pytest.mark.parametrize("sub", ["synth", "validate", "stats", "info"])
def test_help(sub, capsys):
    with pytest.raises(SystemExit) as e:
        main(["data", sub, "--help"])
    assert e.value.code == 0
    assert "usage: omega0 data " + sub in capsys.readouterr().out
