"""`omega0 train stage3 --policy act|dp`: the baselines train on raw frames, save, resume, load."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from omega0.data.keys import IMAGE_EGO, STATE, TASK
from omega0.models import Omega0Policy
from omega0.training.checkpoint import latest_checkpoint
from omega0.training.config import resolve_config
from omega0.training.recipes import make_recipe
from omega0.training.trainer import Trainer


@pytest.mark.parametrize("kind", ["act", "dp"])
def test_baseline_trains_saves_resumes_and_loads(kind, tiny_dataset, tmp_path):
    cfg = resolve_config("tiny", "stage3", [f"datasets={tiny_dataset}", f"policy={kind}", "steps=4", "batch_size=2",
                                            "tensorboard=false", "model.kl_weight=1" if kind == "act" else "lr=1e-3"])
    out = tmp_path / kind
    first = Trainer(cfg, make_recipe(cfg), out).fit(steps=2)
    assert first.step == 2 and all(np.isfinite(first.losses))
    second = Trainer(cfg, make_recipe(cfg), out).fit(resume=out)
    assert second.step == 4 and len(second.losses) == 2
    val = second.val_history[-1]
    assert val["action_mse"] > 0 and ("loss_l1" in val if kind == "act" else "loss_diffusion" in val)
    policy = Omega0Policy.from_pretrained(latest_checkpoint(out))  # what `omega0 eval rollout` loads
    assert policy.kind == kind and policy.config.name == "tiny"
    if kind == "act":
        assert policy.config.kl_weight == 1.0  # model.* overrides reach the baseline's config
    saved = json.loads((out / "train_config.json").read_text())
    assert saved["policy"] == kind and saved["views"] == [IMAGE_EGO]
    obs = {IMAGE_EGO: np.zeros((32, 32, 3), np.uint8), STATE: np.zeros(policy.embodiment.state_dim, np.float32),
           TASK: "pick up the cup"}
    assert policy.eval().sample_actions(obs).shape == (1, 25, 66)
    # init_from: the same baseline's checkpoint, weights carried over
    cfg2 = resolve_config("tiny", "stage3", [f"datasets={tiny_dataset}", f"policy={kind}",
                                             f"init_from={latest_checkpoint(out)}"])
    p2 = make_recipe(cfg2).build_model()
    for (n, a), (_, b) in zip(policy.state_dict().items(), p2.state_dict().items(), strict=False):
        torch.testing.assert_close(a, b, msg=n)


def test_cli_trains_a_baseline_and_refuses_what_does_not_apply(tiny_dataset, tmp_path, capsys):
    from omega0.cli import main

    base = ["train", "stage3", "--config", "tiny", "--dataset", str(tiny_dataset), "--set", "tensorboard=false",
            "--set", "batch_size=2"]
    assert main([*base, "--policy", "dp", "--out", str(tmp_path / "run"), "--steps", "1"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["step"] == 1 and summary["checkpoint"].endswith("step-00000001")
    # eval offline diagnoses ω-0 policies; a baseline checkpoint is refused in one line
    assert main(["eval", "offline", "--checkpoint", str(tmp_path / "run"), "--dataset", str(tiny_dataset)]) == 2
    assert "holds the dp baseline" in capsys.readouterr().err
    # resuming the DP run as ACT (or as ω-0) is refused in one line
    assert main([*base, "--policy", "act", "--resume", str(tmp_path / "run"), "--steps", "2"]) == 2
    err = capsys.readouterr().err
    assert "cannot resume" in err and "policy" in err and "Traceback" not in err
    assert main([*base, "--policy", "act", "vision_init=/nowhere"]) == 2
    assert "ω-0 policy" in capsys.readouterr().err
    assert main([*base, "--policy", "act", "views=observation.images.exo"]) == 2
    assert "model.view" in capsys.readouterr().err
    assert main([*base, "--policy", "act", "model.dimm=3"]) == 2
    assert "did you mean 'dim'" in capsys.readouterr().err
    assert main(["train", "stage3", "--config", "tiny", "--policy", "act", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["policy"] == "act"
    with pytest.raises(ValueError, match="stage1"):
        resolve_config("tiny", "stage1", ["policy=dp"])
