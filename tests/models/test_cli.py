import json

from omega0.cli import main


def test_model_summary_tiny(capsys):
    assert main(["model", "summary", "tiny"]) == 0
    out = capsys.readouterr().out
    for part in ("joint predictor", "action DiT", "DiT x 10", "implied H100"):
        assert part in out


def test_model_summary_json_and_bad_preset(capsys):
    assert main(["model", "summary", "sim", "--steps", "5", "--json"]) == 0
    data = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert data["steps"] == 5 and data["trainable"] > 1_000_000 and data["total_gflops"] > 0
    assert main(["model", "summary", "simm"]) == 2
    assert "did you mean 'sim'" in capsys.readouterr().err
