"""ACT and Diffusion Policy checkpoints run unchanged through `omega0 eval rollout --policy checkpoint`."""

import argparse
import json

import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
import numpy as np
import pytest


def _stats():
    from omega0.data import NormStats

    rng = np.random.default_rng(0)
    return NormStats.from_arrays(rng.normal(size=(64, 49)).astype(np.float32),
                                 rng.normal(size=(64, 66)).astype(np.float32), "g1_dex3")


@pytest.mark.slow
@pytest.mark.parametrize("kind,overrides,execute", [("dp", {}, None), ("act", {"temporal_ensemble": 0.1}, 1)])
def test_baseline_checkpoint_runs_through_the_runtime_executor(kind, overrides, execute, tmp_path, capsys):
    """A tiny, untrained baseline (32 px model; the simulator's 96 px frames are resized) is
    loaded by the rollout's own loader and driven by RecedingHorizonExecutor."""
    import torch

    from omega0.eval.cli import run_rollout
    from omega0.eval.metrics import read_trials_csv
    from omega0.eval.rollout import load_checkpoint_policy
    from omega0.models.baselines import get_baseline_config, make_baseline

    torch.manual_seed(0)
    make_baseline(kind, get_baseline_config(kind, "tiny", **overrides), _stats()).save_pretrained(tmp_path / "ckpt")
    assert load_checkpoint_policy(str(tmp_path / "ckpt")).kind == kind
    args = argparse.Namespace(policy="checkpoint", checkpoint=str(tmp_path / "ckpt"), tasks="pick_and_place",
                              trials=1, seed=0, max_steps=10, controller=None, execute=execute, no_video=True,
                              out=str(tmp_path / "out"), json=True, workers=1)
    assert run_rollout(args) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["tasks"]["pick_and_place"]["mean_steps"] == 10.0  # ran to the step cap
    assert len(read_trials_csv(tmp_path / "out" / "trials.csv")) == 1
