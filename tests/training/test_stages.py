"""Every stage of `tiny` trains 2 steps, saves, resumes to 4 (openpi's train_test pattern)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from omega0.data import NormStats
from omega0.models import Omega0Policy
from omega0.training.checkpoint import latest_checkpoint
from omega0.training.config import resolve_config
from omega0.training.recipes import make_recipe
from omega0.training.sampler import MixtureSampler
from omega0.training.trainer import Trainer


def _train_resume(cfg, out):
    first = Trainer(cfg, make_recipe(cfg), out).fit(steps=2)
    assert first.step == 2 and (out / "step-00000002").is_dir()
    second = Trainer(cfg, make_recipe(cfg), out).fit(resume=out)
    assert second.step == 4 and len(second.losses) == 2 and all(np.isfinite(second.losses))
    return first, second


@pytest.mark.slow
def test_stage2_and_stage3_train_save_resume(tiny_cached, tmp_path):
    common = [f"datasets={tiny_cached}", "steps=4", "tensorboard=true", "batch_size=2"]
    cfg2 = resolve_config("tiny", "stage2", common)
    _, s2 = _train_resume(cfg2, tmp_path / "s2")
    p2 = Omega0Policy.from_pretrained(s2.checkpoint)
    assert p2.config.use_rtc is False and p2.config.lambda_video == cfg2.lambda_video
    assert {"loss_action", "loss_video"} <= set(s2.val_history[-1])
    assert list((tmp_path / "s2" / "tb").glob("events.out.tfevents.*"))
    # Stage 3 starts from the Stage-2 checkpoint's weights and turns training-time RTC on
    cfg3 = resolve_config("tiny", "stage3", common + [f"init_from={s2.checkpoint}"])
    recipe = make_recipe(cfg3)
    p3 = recipe.build_model()
    assert p3.config.use_rtc is True
    for (n, a), (_, b) in zip(p2.state_dict().items(), p3.state_dict().items(), strict=False):
        torch.testing.assert_close(a, b, msg=n)
    _, s3 = _train_resume(cfg3, tmp_path / "s3")
    val = s3.val_history[-1]
    assert "loss_rtc" in val and "action_mse" in val and val["action_mse"] > 0
    policy = Omega0Policy.from_pretrained(latest_checkpoint(tmp_path / "s3"))
    obs = {"observation.images.ego": torch.zeros(32, 32, 3, dtype=torch.uint8),
           "observation.state": np.zeros(policy.embodiment.state_dim, np.float32), "task": "pick up the cup"}
    assert policy.sample_actions(obs).shape == (1, policy.config.horizon, 66)
    state = json.loads((latest_checkpoint(tmp_path / "s3") / "trainer_state.json").read_text())
    assert state["train_config"]["init_from"] == str(s2.checkpoint)


@pytest.mark.slow
def test_stage1_train_save_resume(tiny_dataset, tmp_path):
    from omega0.models.vlm import ActionVLM

    cfg = resolve_config("tiny", "stage1", [f"datasets={tiny_dataset}", "steps=4", "batch_size=2",
                                            "tensorboard=false", "val_batches=1"])
    first, second = _train_resume(cfg, tmp_path / "s1")
    assert "loss_vlm" in second.val_history[-1]
    vlm = ActionVLM.from_pretrained(second.checkpoint)
    assert (second.checkpoint / "norm_stats.json").is_file()
    assert vlm.features(torch.zeros(1, dtype=torch.long), torch.zeros(1, 32, 32, 3, dtype=torch.uint8),
                        ["pick"]).shape[:2] == (1, vlm.num_prefix_tokens)


def test_stage1_lora_trains_only_adapters_and_new_rows(tiny_dataset, tmp_path):
    cfg = resolve_config("tiny", "stage1", [f"datasets={tiny_dataset}", "steps=1", "batch_size=2", "lora=true",
                                            "lora_rank=4", "tensorboard=false", "val_batches=1"])
    recipe = make_recipe(cfg)
    res = Trainer(cfg, recipe, tmp_path / "lora").fit()
    from safetensors.torch import load_file

    trained = load_file(str(res.checkpoint / "train_model.safetensors"))
    total = sum(1 for _ in recipe.build_model().named_parameters())
    assert trained and len(trained) < total
    assert all("lora" in n or "embed" in n or "lm_head" in n or "new_rows" in n for n in trained), sorted(trained)[:5]


def test_mixture_weights_and_merged_norm_stats(tiny_cached, tmp_path):
    import shutil

    from omega0.data.synth import write_synthetic

    other = write_synthetic(tmp_path / "other", episodes=2, frames=30, image_size=(32, 32),
                            views=("observation.images.ego", "observation.images.exo"), seed=3)
    shutil.copytree(tiny_cached / "cache", other / "cache")  # wrong rows for this dataset: must be caught
    cfg = resolve_config("tiny", "stage2", [f"datasets={tiny_cached},{other}", "dataset_weights=3,1"])
    from omega0.training.cache import CacheError

    with pytest.raises(CacheError, match="stale"):
        make_recipe(cfg)
    shutil.rmtree(other / "cache")
    cfg = resolve_config("tiny", "stage2", [f"datasets={tiny_cached},{other}", "dataset_weights=3,1",
                                            "use_cache=false"])
    recipe = make_recipe(cfg)
    merged = NormStats.merge([NormStats.from_dataset(tiny_cached), NormStats.from_dataset(other)])
    assert recipe.describe["norm_stats_fingerprint"] == merged.fingerprint()
    s = MixtureSampler(recipe.sizes, recipe.weights, seed=0)
    order = s.epoch_order(0)
    first = (order < recipe.sizes[0]).mean()
    assert abs(first - 0.75) < 0.02
    item = recipe.train_dataset[recipe.sizes[0]]  # the first item of the second dataset (raw frames)
    assert item["observation.images.ego"].shape == (32, 32, 3)


def test_online_encoders_with_mixed_views(tiny_dataset, tmp_path):
    """use_cache=false: raw frames of two views in one batch, the frozen encoders run online."""
    cfg = resolve_config("tiny", "stage2", [f"datasets={tiny_dataset}", "use_cache=false", "steps=2",
                                            "views=observation.images.ego,observation.images.exo",
                                            "batch_size=4", "tensorboard=false"])
    recipe = make_recipe(cfg)
    batch = recipe.collate([recipe.train_dataset[i] for i in range(4)])  # (frame, view) pairs alternate views
    assert batch["view"].tolist() == [0, 1, 0, 1]
    assert batch["observation.images.exo"].shape == (4, 32, 32, 3)
    res = Trainer(cfg, recipe, tmp_path / "online").fit()
    assert res.step == 2 and all(np.isfinite(res.losses))


def test_sampler_distributed_partition_and_resume():
    s = MixtureSampler([10, 7], None, seed=1)
    full = [next(it) for it in [iter(s)] for _ in range(40)]
    ranks = [MixtureSampler([10, 7], None, seed=1, rank=r, world_size=2) for r in range(2)]
    parts = [[x for _, x in zip(range(9), iter(r), strict=False)] for r in ranks]
    assert sorted(full[:17]) == list(range(17))  # one epoch = every item once
    padded = full[:17] + full[:1]  # padded to a multiple of the world size, as DistributedSampler does
    assert parts[0] == padded[0::2] and parts[1] == padded[1::2]
    assert set(parts[0] + parts[1]) == set(range(17))
    s2 = MixtureSampler([10, 7], None, seed=1)
    s2.set_position(23)
    assert [x for _, x in zip(range(17), iter(s2), strict=False)] == full[23:40]


def test_cli_train_and_missing_cache(tiny_cached, tmp_path, capsys):
    from omega0.cli import main

    rc = main(["train", "stage2", "--config", "tiny", "--dataset", str(tiny_cached), "--out", str(tmp_path / "run"),
               "--steps", "1", "--set", "batch_size=2", "tensorboard=false"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["step"] == 1 and summary["checkpoint"].endswith("step-00000001")
    assert main(["train", "stage2", "--config", "tiny", "batchsize=3"]) == 2
    assert "did you mean 'batch_size'" in capsys.readouterr().err
    empty = tmp_path / "empty"
    import shutil

    shutil.copytree(tiny_cached, empty, ignore=shutil.ignore_patterns("cache"))
    assert main(["train", "stage3", "--config", "tiny", "--dataset", str(empty), "--out", str(tmp_path / "r2")]) == 2
    assert f"omega0 cache build --dataset {empty} --encoder" in capsys.readouterr().err
    # resuming with a changed batch size, or from a run with no complete checkpoint: one line, exit 2
    base = ["train", "stage2", "--config", "tiny", "--dataset", str(tiny_cached), "--set", "tensorboard=false"]
    assert main([*base, "--resume", str(tmp_path / "run"), "--steps", "2", "batch_size=4"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "omega0 train stage2: cannot resume" in err and "batch_size" in err
    assert main([*base, "--resume", str(empty)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "--resume: no complete checkpoint" in err


def test_omni_views_are_those_the_datasets_tasks_pick(tiny_dataset, tmp_path):
    """Omni mode trains on (and caches) the views its datasets' instructions map to; without a
    readable dataset, every view the mode can pick."""
    import dataclasses

    from omega0.data.keys import IMAGE_EGO, IMAGE_EXO
    from omega0.training.recipes import model_config, resolve_views

    cfg = resolve_config("tiny", "stage3", ["model.view_mode=omni", f"datasets={tiny_dataset}"])
    mc = model_config(cfg)
    assert resolve_views(cfg, mc)[0] == (IMAGE_EGO,)  # no synthetic instruction maps to the exo camera
    fridge = dataclasses.replace(mc, task_views=(("fridge", IMAGE_EXO),))
    views, pick = resolve_views(cfg, fridge)
    assert views == (IMAGE_EGO, IMAGE_EXO) and pick("open the fridge door") == IMAGE_EXO
    missing = resolve_config("tiny", "stage3", ["model.view_mode=omni", f"datasets={tmp_path / 'none'}"])
    assert resolve_views(missing, mc)[0] == tuple(sorted({mc.default_view, *(v for _, v in mc.task_views)}))
