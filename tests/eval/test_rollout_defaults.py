"""`omega0 eval rollout` defaults: the shipped policy, and a simulated delay of 0 steps."""

import argparse

import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
import pytest


class _Captured(Exception):
    pass


def _parse(*argv):
    from omega0.eval.cli import add_rollout_parser

    parser = argparse.ArgumentParser()
    add_rollout_parser(parser.add_subparsers())
    return parser.parse_args(["rollout", *argv])


def _captured_config(monkeypatch, args):
    """The RolloutConfig `run_rollout` would run (nothing is rolled out)."""
    from omega0.eval import rollout
    from omega0.eval.cli import run_rollout

    seen = {}

    def fake_run_trials(cfg, **kwargs):
        seen["cfg"] = cfg
        raise _Captured

    monkeypatch.setattr(rollout, "run_trials", fake_run_trials)
    with pytest.raises(_Captured):
        run_rollout(args)
    return seen["cfg"]


def test_checkpoint_policy_defaults_to_the_shipped_one(tmp_path, monkeypatch):
    shipped = tmp_path / "policy"
    shipped.mkdir()
    monkeypatch.setattr("omega0.sim.assets.shipped_policy_dir", lambda: shipped)
    cfg = _captured_config(monkeypatch, _parse("--policy", "checkpoint", "--tasks", "pick_and_place"))
    assert cfg.checkpoint == str(shipped) and cfg.delay == 0 and cfg.noise_scale is None
    other = tmp_path / "mine"
    other.mkdir()
    cfg = _captured_config(monkeypatch, _parse("--policy", "checkpoint", "--checkpoint", str(other),
                                               "--tasks", "pick_and_place", "--delay", "3", "--noise-scale", "0"))
    assert cfg.checkpoint == str(other) and cfg.delay == 3 and cfg.noise_scale == 0.0


def test_missing_shipped_policy_says_how_to_get_one(tmp_path, monkeypatch, capsys):
    from omega0.eval.cli import run_rollout

    monkeypatch.setattr("omega0.sim.assets.shipped_policy_dir", lambda: tmp_path / "policy")
    assert run_rollout(_parse("--policy", "checkpoint", "--tasks", "pick_and_place")) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "policy") in err and "--checkpoint DIR" in err and "omega0 train" in err


def test_shipped_policy_lives_beside_the_shipped_controller():
    from omega0.sim.assets import shipped_policy_dir
    from omega0.sim.controller import DEFAULT_DIR

    assert shipped_policy_dir().name == "policy"
    assert shipped_policy_dir().parent == DEFAULT_DIR.resolve().parent
