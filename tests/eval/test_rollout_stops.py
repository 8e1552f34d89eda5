"""Issue 31 #4, #7, #8: a broken checkpoint is never reported as a weak one; rollout arguments are
range-checked at parse time; `eval score` escapes task names."""

import argparse
import csv
import json

import pytest

from omega0.cli import main


def _nan_checkpoint(tmp_path):
    import numpy as np
    import torch

    from omega0.data import NormStats
    from omega0.models import Omega0Policy, get_config

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    stats = NormStats.from_arrays(rng.normal(size=(64, 49)).astype(np.float32),
                                  rng.normal(size=(64, 66)).astype(np.float32), "g1_dex3")
    policy = Omega0Policy(get_config("tiny"), stats)
    with torch.no_grad():
        for p in policy.parameters():
            p.fill_(float("nan"))
    return policy.save_pretrained(tmp_path / "nan-ckpt")


@pytest.mark.slow
def test_a_nan_checkpoint_is_a_safety_stop_in_the_csv_and_report_and_exits_1(tmp_path, capsys):
    import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)

    from omega0.eval.cli import run_rollout

    out = tmp_path / "out"
    args = argparse.Namespace(policy="checkpoint", checkpoint=str(_nan_checkpoint(tmp_path)), tasks="pick_and_place",
                              trials=1, seed=0, max_steps=10, controller=None, execute=None, no_video=True,
                              out=str(out), json=True, workers=1)
    assert run_rollout(args) == 1
    captured = capsys.readouterr()
    err = [line for line in captured.err.splitlines() if line.startswith("omega0 eval rollout:")]
    assert len(err) == 1 and "1 of 1 trials were stopped, not failed" in err[0] and "safety stop" in err[0], err
    report = json.loads(captured.out.strip().splitlines()[-1])
    assert report["tasks"]["pick_and_place"]["stopped"] == 1
    assert report["stopped_trials"][0]["trial"] == 0 and "safety stop" in report["stopped_trials"][0]["reason"]
    rows = list(csv.DictReader((out / "trial_status.csv").open()))
    assert [(r["task"], r["trial"], r["status"]) for r in rows] == [("pick_and_place", "0", "stopped")]
    assert "safety stop" in rows[0]["reason"]
    assert "Trials stopped, not failed" in (out / "report.md").read_text()
    assert json.loads((out / "report.json").read_text())["stopped_trials"] == report["stopped_trials"]
    args.allow_stops = True
    assert run_rollout(args) == 0


@pytest.mark.parametrize("argv, problem", [
    (["--trials", "10000000000000"], "--trials"),
    (["--trials", "0"], "--trials"),
    (["--workers", "0"], "--workers"),
    (["--delay", "100000"], "--delay"),
    (["--noise-scale", "nan"], "--noise-scale"),
    (["--max-steps", "0"], "--max-steps"),
    (["--execute", "0"], "--execute"),
])
def test_rollout_numbers_are_refused_at_parse_time(capsys, argv, problem):
    import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
    with pytest.raises(SystemExit) as exit_:
        main(["eval", "rollout", "--policy", "expert", "--tasks", "pick_and_place", *argv])
    assert exit_.value.code == 2
    assert problem in capsys.readouterr().err.strip().splitlines()[-1]


def test_duplicated_tasks_are_refused_not_run_twice(capsys):
    import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
    assert main(["eval", "rollout", "--policy", "expert", "--tasks", "pick_and_place,pick_and_place"]) == 2
    assert "given more than once" in capsys.readouterr().err


def test_eval_score_escapes_task_names(tmp_path, capsys):
    path = tmp_path / "trials.csv"
    path.write_text("task,trial,stage,completed\n\x1b[31mred\u202e,0,1,1\n")
    assert main(["eval", "score", str(path)]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\u202e" not in out and "\\x1b[31mred\\u202e" in out
