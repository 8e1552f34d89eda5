"""The trainer's machinery on a stand-in model: exact resume, checkpoints, EMA, signals, configs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from omega0.training import checkpoint as ckpt_io
from omega0.training.config import TrainConfig, get_train_config, resolve_config
from omega0.training.trainer import Trainer

from standin import StandInModel, standin_recipe

HERE = Path(__file__).parent


def _cfg(**kw) -> TrainConfig:
    base = dict(name="tiny", stage="stage2", batch_size=8, steps=12, lr=1e-2, warmup_steps=3,
                ema_decay=0.9, keep_last=2, deterministic=True, tensorboard=False, val_batches=2)
    base.update(kw)
    return TrainConfig(**base)


def test_exact_resume(tmp_path):
    """2N steps straight == N steps, stop, resume, N more (loss per step to 1e-6, weights too)."""
    cfg = _cfg(steps=12, save_every=0)
    straight = Trainer(cfg, standin_recipe(), tmp_path / "a").fit()
    first = Trainer(cfg, standin_recipe(), tmp_path / "b").fit(steps=6)
    assert first.checkpoint is not None and first.checkpoint.name == "step-00000006"
    second = Trainer(cfg, standin_recipe(), tmp_path / "b").fit(resume=tmp_path / "b")
    assert len(straight.losses) == 12 and len(second.losses) == 6
    torch.testing.assert_close(torch.tensor(first.losses + second.losses, dtype=torch.float64),
                               torch.tensor(straight.losses, dtype=torch.float64), atol=1e-6, rtol=0)
    a = load_file(str(straight.checkpoint / "train_model.safetensors"))
    b = load_file(str(second.checkpoint / "train_model.safetensors"))
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-6, rtol=0)
    ea, eb = (load_file(str(c / "ema.safetensors")) for c in (straight.checkpoint, second.checkpoint))
    for k in ea:
        torch.testing.assert_close(ea[k], eb[k], atol=1e-6, rtol=0)
    # the loss did fall, and the random stream is really used (a changed seed changes the losses)
    assert straight.losses[-1] < straight.losses[0]
    other = Trainer(_cfg(steps=3, seed=5), standin_recipe(), tmp_path / "c").fit()
    assert abs(other.losses[0] - straight.losses[0]) > 1e-6


def test_checkpoint_layout_frozen_and_ema(tmp_path):
    cfg = _cfg(steps=6, save_every=2, keep_last=2)
    res = Trainer(cfg, standin_recipe(), tmp_path).fit()
    names = sorted(p.name for p in ckpt_io.list_checkpoints(tmp_path))
    assert names == ["step-00000004", "step-00000006"]  # keep_last=2
    c = res.checkpoint
    for f in ("model.safetensors", "config.json", "train_model.safetensors", "ema.safetensors",
              "optimizer.safetensors", "optimizer.json", "rng.safetensors", "trainer_state.json"):
        assert (c / f).is_file(), f
    state = json.loads((c / "trainer_state.json").read_text())
    assert state["step"] == 6 and state["data_position"]["global_samples_seen"] == 48
    assert TrainConfig.from_dict(state["train_config"]) == cfg
    # the saved policy carries the EMA weights; train_model the raw ones; the frozen part untouched
    policy = StandInModel.from_pretrained(c)
    ema, raw = load_file(str(c / "ema.safetensors")), load_file(str(c / "train_model.safetensors"))
    assert set(raw) == {n for n, _ in policy.named_parameters() if not n.startswith("encoders.")}
    for n, p in policy.named_parameters():
        if n in ema:
            torch.testing.assert_close(p.detach(), ema[n])
    assert any((ema[n] - raw[n]).abs().max() > 1e-6 for n in raw)
    torch.manual_seed(0)
    fresh = StandInModel()
    torch.testing.assert_close(policy.encoders.weight, fresh.encoders.weight)
    assert res.val_history and res.val_history[-1]["step"] == 6 and "mse_0" in res.val_history[-1]


def test_resume_refuses_changed_data_config(tmp_path):
    Trainer(_cfg(steps=2), standin_recipe(), tmp_path).fit()
    with pytest.raises(ckpt_io.CheckpointError, match="batch_size"):
        Trainer(_cfg(steps=4, batch_size=4), standin_recipe(), tmp_path).fit(resume=tmp_path)


def test_configs_and_overrides():
    for name in ("tiny", "sim", "full"):
        for stage in ("stage1", "stage2", "stage3"):
            cfg = get_train_config(name, stage)
            assert cfg.stage == stage and cfg.name == name
    cfg = resolve_config("tiny", "stage3", ["lr=3e-4", "--steps=7", "ema=false", "views=observation.images.ego,"
                                            "observation.images.exo", "init_from=none", "model.horizon=16"])
    assert cfg.lr == 3e-4 and cfg.steps == 7 and cfg.ema is False and cfg.init_from is None
    assert cfg.views == ("observation.images.ego", "observation.images.exo")
    assert cfg.model_overrides == (("horizon", 16),)
    with pytest.raises(ValueError, match="did you mean 'batch_size'"):
        resolve_config("tiny", "stage2", ["batchsize=3"])
    with pytest.raises(KeyError, match="did you mean 'tiny'"):
        get_train_config("tiyn")
    with pytest.raises(ValueError, match="expected int"):
        resolve_config("tiny", "stage2", ["steps=many"])
    with pytest.raises(ValueError, match="dataset_weights"):
        TrainConfig(datasets=("a", "b"), dataset_weights=(1.0,))


@pytest.mark.slow
def test_sigterm_writes_checkpoint_then_exits(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, str(HERE / "_run_standin.py"), str(out), "100000", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        _wait_for(lambda: (out / "train_config.json").exists(), proc, 60)  # written just before the loop
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=60)
    finally:
        proc.kill()
    log = proc.stdout.read().decode()
    assert rc == 0, log
    ck = ckpt_io.latest_checkpoint(out)
    step = json.loads((ck / "trainer_state.json").read_text())["step"]
    assert 0 < step < 100000
    StandInModel.from_pretrained(ck)


@pytest.mark.slow
def test_sigkill_during_checkpoint_write_keeps_previous(tmp_path):
    """SIGKILL while a checkpoint is half written: the previous one stays complete and resumable."""
    out = tmp_path / "run"
    # save every step; the child's writer pauses after the model file (see _run_standin.py)
    proc = subprocess.Popen([sys.executable, str(HERE / "_run_standin.py"), str(out), "50", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        _wait_for(lambda: (out / "writing").exists(), proc, 120)  # the child is inside its 3rd write
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    partial = list(out.glob(".tmp-step-*"))
    assert partial and (partial[0] / "model.safetensors").exists(), "the kill should leave a partial write"
    assert not (partial[0] / "trainer_state.json").exists()
    ck = ckpt_io.latest_checkpoint(out)
    assert ck.name == "step-00000002"  # the two complete ones survive; the third never appears
    StandInModel.from_pretrained(ck)  # loadable
    step = json.loads((ck / "trainer_state.json").read_text())["step"]
    res = Trainer(_cfg(steps=step + 2, save_every=1), standin_recipe(), out).fit(resume=out)
    assert res.step == step + 2 and not list(out.glob(".tmp-step-*"))


def _wait_for(cond, proc, timeout):
    t0 = time.time()
    while not cond():
        if proc.poll() is not None:
            raise AssertionError(f"child exited early ({proc.returncode}): {proc.stdout.read().decode()[-3000:]}")
        if time.time() - t0 > timeout:
            raise AssertionError("timed out waiting for the child")
        time.sleep(0.002)


def _lr_at(run: Path, step: int) -> float:
    state = json.loads((run / ckpt_io.step_dir_name(step) / "trainer_state.json").read_text())
    return state["scheduler"]["_last_lr"][0]


def test_resume_with_more_steps_extends_the_schedule(tmp_path, caplog):
    """--steps 3, then --steps 6 --resume: steps 4-6 follow a 6-step run's lr, not the 3-step floor (issue 15 #7)."""
    torch.set_num_threads(1)
    cfg = dict(save_every=1, keep_last=10, warmup_steps=1)
    Trainer(_cfg(steps=3, **cfg), standin_recipe(), tmp_path / "a").fit()
    with caplog.at_level("WARNING", logger="omega0.training.trainer"):
        Trainer(_cfg(steps=6, **cfg), standin_recipe(), tmp_path / "a").fit(resume=tmp_path / "a")
    assert "steps 3 -> 6" in caplog.text
    Trainer(_cfg(steps=6, **cfg), standin_recipe(), tmp_path / "b").fit()
    for step in (4, 5, 6):
        assert _lr_at(tmp_path / "a", step) == pytest.approx(_lr_at(tmp_path / "b", step), rel=1e-9), step
    assert _lr_at(tmp_path / "a", 4) > 2 * _lr_at(tmp_path / "a", 3 + 3)  # not stuck at the floor
    # resuming with the config it was saved with changes nothing and says nothing
    caplog.clear()
    with caplog.at_level("WARNING", logger="omega0.training.trainer"):
        Trainer(_cfg(steps=6, **cfg), standin_recipe(), tmp_path / "b").fit(resume=tmp_path / "b" / "step-00000004")
    assert "laid out again" not in caplog.text
    assert _lr_at(tmp_path / "b", 5) == pytest.approx(_lr_at(tmp_path / "a", 5), rel=1e-9)


@pytest.mark.parametrize("killed_after", [1, 0], ids=["between-renames", "before-renames"])
def test_resave_killed_between_renames_keeps_the_step(tmp_path, monkeypatch, killed_after):
    """A re-save of step N killed after `step-N -> .tmp-old-*` keeps step N resumable, and the
    next save puts it back under `step-N` and leaves no `.tmp-*` behind (issue 15 #8)."""
    torch.set_num_threads(1)
    run = tmp_path / "run"
    Trainer(_cfg(steps=2, save_every=1), standin_recipe(), run).fit()
    trainer = Trainer(_cfg(steps=2, save_every=1), standin_recipe(), run)
    trainer._setup(run)  # resumed at step 2: saving now re-saves step-00000002
    real_replace, calls = os.replace, []

    def dying_replace(src, dst):  # the process "dies" at the directory rename after `killed_after` of them
        if not os.path.isdir(src):  # a file's atomic write inside the new checkpoint
            return real_replace(src, dst)
        if len(calls) == killed_after:
            raise SystemExit("killed")
        calls.append((src, dst))
        real_replace(src, dst)

    monkeypatch.setattr(ckpt_io.os, "replace", dying_replace)
    with pytest.raises(SystemExit):
        trainer.save()
    monkeypatch.setattr(ckpt_io.os, "replace", real_replace)
    trainer.close()
    if killed_after == 1:
        assert not (run / "step-00000002").exists() and list(run.glob(".tmp-old-step-00000002-*"))
    ck = ckpt_io.latest_checkpoint(run)
    assert json.loads((ck / "trainer_state.json").read_text())["step"] == 2
    StandInModel.from_pretrained(ck)
    res = Trainer(_cfg(steps=3, save_every=1), standin_recipe(), run).fit(resume=run)
    assert res.step == 3
    assert sorted(p.name for p in run.iterdir() if p.name.startswith(("step-", ".tmp"))) == [
        "step-00000002", "step-00000003"]
