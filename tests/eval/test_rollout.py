"""Closed-loop rollouts: expert and replay on one task and trial write the CSV and the report."""

import argparse
import json

import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
import pytest


def _args(out, policy, **kw):
    base = dict(policy=policy, checkpoint=None, tasks="pick_and_place", trials=1, seed=0, max_steps=20,
                controller=None, execute=None, no_video=False, out=str(out), json=True, workers=1)
    base.update(kw)
    return argparse.Namespace(**base)


def _tiny_checkpoint(tmp_path):
    """A tiny, untrained Omega0Policy checkpoint."""
    import numpy as np
    import torch

    from omega0.data import NormStats
    from omega0.models import Omega0Policy, get_config

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    stats = NormStats.from_arrays(rng.normal(size=(64, 49)).astype(np.float32),
                                  rng.normal(size=(64, 66)).astype(np.float32), "g1_dex3")
    return Omega0Policy(get_config("tiny"), stats).save_pretrained(tmp_path / "ckpt")


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["expert", "replay"])
def test_rollout_writes_csv_report_and_video(tmp_path, policy, capsys):
    from omega0.eval.cli import run_rollout
    from omega0.eval.metrics import read_trials_csv

    out = tmp_path / policy
    assert run_rollout(_args(out, policy)) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["policy"] == policy and set(report["tasks"]) == {"pick_and_place"}
    results = read_trials_csv(out / "trials.csv")
    assert len(results) == 1 and results[0].trial == 0 and len(results[0].completed) == 3
    assert (out / "report.json").is_file() and (out / "report.md").is_file()
    assert (out / "videos" / "pick_and_place.mp4").stat().st_size > 1000
    if policy == "replay":
        assert "expert_success_rate" in report["tasks"]["pick_and_place"]
        assert len(read_trials_csv(out / "expert_trials.csv")) == 1


def test_replay_reproduces_the_expert_trajectory():
    """Same seed, same latents: the open-loop replay reaches the same robot state as the expert run."""
    import numpy as np

    from omega0.eval.rollout import run_expert, run_replay
    from omega0.sim.collect import load_codec, make_env

    codec = load_codec()
    env = make_env("pick_and_place", codec=codec, render=False)
    try:
        _, steps, actions = run_expert(env, 4, codec, 15, None)
        expert_state = env.world.robot_state()
        _, rsteps = run_replay(env, 4, actions, 15, None)
        np.testing.assert_allclose(env.world.robot_state(), expert_state, atol=1e-6)
    finally:
        env.close()
    assert steps == rsteps == len(actions) == 15


def test_bad_arguments_are_refused(tmp_path, capsys, monkeypatch):
    from omega0.eval.cli import run_rollout

    monkeypatch.setattr("omega0.sim.assets.shipped_policy_dir", lambda: tmp_path / "no-policy")
    assert run_rollout(_args(tmp_path, "checkpoint")) == 2  # no --checkpoint, and none shipped
    assert "no policy is shipped yet" in capsys.readouterr().err
    assert run_rollout(_args(tmp_path, "expert", delay=-1)) == 2
    assert "--delay" in capsys.readouterr().err
    assert run_rollout(_args(tmp_path, "expert", noise_scale=1.5)) == 2
    assert "--noise-scale" in capsys.readouterr().err
    assert run_rollout(_args(tmp_path, "expert", tasks="pick_and_plice")) == 2
    assert "did you mean 'pick_and_place'" in capsys.readouterr().err


def test_checkpoint_policy_runs_through_the_runtime_executor(tmp_path, capsys):
    """A (tiny, untrained) Omega0Policy checkpoint is loaded and driven by RecedingHorizonExecutor."""
    from omega0.eval.cli import run_rollout
    from omega0.eval.metrics import read_trials_csv

    args = _args(tmp_path / "out", "checkpoint", checkpoint=str(_tiny_checkpoint(tmp_path)), max_steps=10,
                 no_video=True)
    assert run_rollout(args) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["tasks"]["pick_and_place"]["mean_steps"] == 10.0  # ran to the step cap
    assert len(read_trials_csv(tmp_path / "out" / "trials.csv")) == 1


def test_a_run_directory_loads_its_latest_checkpoint(tmp_path):
    """`--checkpoint RUN` (a training run directory) means its newest complete step-XXXXXXXX."""
    import numpy as np
    import torch

    from omega0.data import NormStats
    from omega0.eval.rollout import load_checkpoint_policy
    from omega0.models import Omega0Policy, get_config
    from omega0.training.checkpoint import STATE_FILE, CheckpointError

    rng = np.random.default_rng(0)
    stats = NormStats.from_arrays(rng.normal(size=(64, 49)).astype(np.float32),
                                  rng.normal(size=(64, 66)).astype(np.float32), "g1_dex3")
    run = tmp_path / "run"
    for step in (1, 2):
        torch.manual_seed(step)
        d = Omega0Policy(get_config("tiny"), stats).save_pretrained(run / f"step-{step:08d}")
        (d / STATE_FILE).write_text(json.dumps({"step": step}))
    torch.manual_seed(2)
    newest = Omega0Policy(get_config("tiny"), stats).state_dict()
    loaded = load_checkpoint_policy(str(run)).state_dict()
    assert all(torch.equal(loaded[k], v) for k, v in newest.items() if not k.startswith("encoders."))
    with pytest.raises(CheckpointError, match="no complete checkpoint"):
        load_checkpoint_policy(str(tmp_path))


@pytest.mark.slow
def test_trials_spread_over_workers_give_the_same_results(tmp_path):
    """Two worker processes, one job per trial: the same stages and steps, in the same order, as
    one process (a trial depends on its seed and settings only), and trial 0's video is recorded."""
    from omega0.eval.rollout import RolloutConfig, run_trials

    cfg = RolloutConfig(policy="checkpoint", checkpoint=str(_tiny_checkpoint(tmp_path)),
                        tasks=("pick_and_place", "wipe_table"), trials=2, seed=3, max_steps=12, out=str(tmp_path / "o"))
    one, ex_one = run_trials(cfg, progress=False, workers=1)
    two, ex_two = run_trials(cfg, progress=False, workers=2)
    assert [(r.task, r.trial, r.completed) for r in one] == [(r.task, r.trial, r.completed) for r in two]
    assert {t: e["steps"] for t, e in ex_one.items()} == {t: e["steps"] for t, e in ex_two.items()}
    assert all(e["video"].endswith(f"{t}.mp4") for t, e in ex_two.items())
