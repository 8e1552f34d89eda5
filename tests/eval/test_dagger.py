"""`omega0 sim collect --dagger CHECKPOINT`: a DAgger round (takeover variant, omega0.eval.dagger), issue 29 #3."""

import json

import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
import pytest


def _tiny_checkpoint(tmp_path):
    """A tiny, untrained Omega0Policy checkpoint (as tests/eval/test_rollout.py builds it)."""
    import numpy as np
    import torch

    from omega0.data import NormStats
    from omega0.models import Omega0Policy, get_config

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    stats = NormStats.from_arrays(rng.normal(size=(64, 49)).astype(np.float32),
                                  rng.normal(size=(64, 66)).astype(np.float32), "g1_dex3")
    return Omega0Policy(get_config("tiny"), stats).save_pretrained(tmp_path / "ckpt")


def test_plan_is_deterministic_and_beta_picks_expert_episodes():
    from omega0.eval.dagger import plan_episode

    plans = [plan_episode(s, 0.0, (60, 240)) for s in range(50)]
    assert plans == [plan_episode(s, 0.0, (60, 240)) for s in range(50)]
    assert all(m == "takeover" and 60 <= t <= 240 for m, t in plans)
    assert len({t for _, t in plans}) > 10
    assert all(plan_episode(s, 1.0, (60, 240)) == ("expert", None) for s in range(20))
    assert 5 < sum(plan_episode(s, 0.5, (60, 240))[0] == "expert" for s in range(40)) < 35


@pytest.mark.slow
def test_dagger_round_end_to_end_writes_a_dataset_that_validates(tmp_path, capsys):
    """A tiny policy drives 5-10 steps, the expert takes over and is recorded until the step cap; the
    dataset (the collect writer's) validates, and the JSON reports the round."""
    from omega0.cli import main

    ckpt = _tiny_checkpoint(tmp_path)
    out = tmp_path / "round1"
    rc = main(["sim", "collect", "--task", "pick_and_place", "--dagger", str(ckpt), "--episodes", "2",
               "--seed", "3", "--out", str(out), "--max-steps", "30", "--takeover-range", "5,10",
               "--action-noise", "0.05", "--keep-failed", "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["mode"] == "dagger-takeover" and s["attempted"] == 2 and s["policy_episodes"] == 2
    assert s["policy_solved_before_takeover"] == 0 and s["takeovers"] == 2
    assert all(5 <= t <= 10 for t in s["takeover_steps"])
    assert s["kept"] == 2 and s["expert_succeeded_after_takeover"] == 0  # the 30-step cap: kept by --keep-failed
    assert s["frames"] == sum(30 - t for t in s["takeover_steps"])  # the expert's frames only
    assert main(["data", "validate", str(out)]) == 0
    assert f"2 episodes, {s['frames']} frames checked; 0 errors" in capsys.readouterr().out


def test_dagger_refuses_tasks_whose_expert_cannot_take_over(tmp_path, capsys):
    from omega0.cli import main

    rc = main(["sim", "collect", "--task", "wipe_table", "--dagger", str(tmp_path), "--episodes", "1",
               "--out", str(tmp_path / "x")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "wipe_table" in err and "pick_and_place" in err
    assert main(["sim", "collect", "--task", "pick_and_place", "--beta", "0.5", "--episodes", "1",
                 "--out", str(tmp_path / "y")]) == 2
    assert "--dagger" in capsys.readouterr().err
