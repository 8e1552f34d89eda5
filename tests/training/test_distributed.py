"""2-process DDP on CPU (gloo) gives the 1-process result at the same global batch."""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from safetensors.torch import load_file

from omega0.training.config import TrainConfig
from omega0.training.distributed import cleanup_distributed, init_distributed
from omega0.training.trainer import Trainer

from standin import standin_recipe


def _cfg(**kw):
    base = dict(stage="stage2", batch_size=8, steps=6, lr=1e-2, warmup_steps=1, tensorboard=False,
                deterministic=True, ema_decay=0.9)
    base.update(kw)
    return TrainConfig(**base)


def _worker(rank: int, world: int, port: int, out: str) -> None:
    torch.set_num_threads(1)
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    env = init_distributed("cpu")
    try:
        # 3 steps on 2 ranks, stop (checkpoint), then resume the 2-rank run to 6 steps
        for part, (steps, resume) in enumerate(((3, None), (None, out))):
            trainer = Trainer(_cfg(), standin_recipe(noise=0.0), out, env)
            res = trainer.fit(resume=resume, steps=steps)
            if env.is_main:
                Path(out, f"losses-{part}.json").write_text(json.dumps(res.losses))
            del trainer
        # with a random loss (noise per rank): 6 straight == 3 + resume + 3 (per-rank RNG saved)
        losses = {}
        for name, parts in (("straight", ((None, None),)), ("resumed", ((3, None), (None, True)))):
            d = str(Path(out, "noisy-" + name))
            losses[name] = []
            for steps, resume in parts:
                trainer = Trainer(_cfg(), standin_recipe(noise=0.1), d, env)
                losses[name] += trainer.fit(resume=d if resume else None, steps=steps).losses
                del trainer
        if env.is_main:
            Path(out, "noisy.json").write_text(json.dumps(losses))
    finally:
        cleanup_distributed()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_ddp_two_processes_match_one(tmp_path):
    one = Trainer(_cfg(), standin_recipe(noise=0.0), tmp_path / "one").fit()
    out = str(tmp_path / "two")
    mp.spawn(_worker, args=(2, _free_port(), out), nprocs=2, join=True)
    two = json.loads(Path(out, "losses-0.json").read_text()) + json.loads(Path(out, "losses-1.json").read_text())
    torch.testing.assert_close(torch.tensor(two), torch.tensor(one.losses), atol=1e-5, rtol=0)
    a = load_file(str(one.checkpoint / "train_model.safetensors"))
    b = load_file(str(Path(out, "step-00000006", "train_model.safetensors")))
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-5, rtol=0)
    noisy = json.loads(Path(out, "noisy.json").read_text())
    assert len(noisy["straight"]) == 6
    torch.testing.assert_close(torch.tensor(noisy["resumed"]), torch.tensor(noisy["straight"]), atol=1e-6, rtol=0)


def _fsdp_worker(rank: int, world: int, port: int, out: str, dataset: str) -> None:
    torch.set_num_threads(1)
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    from omega0.training.recipes import make_recipe

    env = init_distributed("cpu")
    try:
        cfg = _stage1_cfg(dataset)
        trainer = Trainer(cfg, make_recipe(cfg), out, env)
        res = trainer.fit()
        if env.is_main:
            Path(out, "losses.json").write_text(json.dumps(res.losses))
            Path(out, "val.json").write_text(json.dumps(res.val_history))
        del trainer
    finally:
        cleanup_distributed()


def _stage1_cfg(dataset):
    from omega0.training.config import resolve_config

    return resolve_config("tiny", "stage1", [f"datasets={dataset}", "steps=3", "batch_size=4", "tensorboard=false",
                                             "val_batches=1", "ema=false", "val_generate_tokens=6"])


@pytest.mark.slow
def test_fsdp2_stage1_two_processes_match_one(tiny_dataset, tmp_path):
    """Stage 1 under FSDP2 (fully_shard) on 2 gloo processes == 1 process; its checkpoint loads.

    L_vlm is a mean over each rank's target tokens and the ranks' counts differ; the recipe's
    loss_count reweights the ranks so the all-reduced gradient is the 1-process one (without
    it the losses differed by ~5e-3 here).
    """
    from omega0.models.vlm import ActionVLM
    from omega0.training.recipes import make_recipe

    cfg = _stage1_cfg(tiny_dataset)
    one = Trainer(cfg, make_recipe(cfg), tmp_path / "one").fit()
    out = str(tmp_path / "two")
    mp.spawn(_fsdp_worker, args=(2, _free_port(), out, str(tiny_dataset)), nprocs=2, join=True)
    two = json.loads(Path(out, "losses.json").read_text())
    # generation-based validation (constrained decoding) runs under FSDP too; greedy decoding of
    # a random tiny VLM has near-ties, so weights equal to ~1e-5 may flip a token: loose bound
    val2 = json.loads(Path(out, "val.json").read_text())[-1]
    assert abs(val2["action_l1"] - one.val_history[-1]["action_l1"]) < 0.05
    torch.testing.assert_close(torch.tensor(two), torch.tensor(one.losses), atol=1e-5, rtol=0)
    a = ActionVLM.from_pretrained(one.checkpoint).state_dict()
    b = ActionVLM.from_pretrained(Path(out, "step-00000003")).state_dict()
    for k in a:
        torch.testing.assert_close(a[k].float(), b[k].float(), atol=1e-4, rtol=0, msg=k)
