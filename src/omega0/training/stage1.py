"""Stage 1 recipe: the whole-body action VLM (omega0.models.vlm.ActionVLM) on FAST tokens.

The FAST tokenizer is the one given (`fast_tokenizer=DIR`, fitted by `omega0 tokenizer fit`,
its NormStats beside it) or, without one, fitted here on the run's datasets. Images are the
raw views (the VLM is what Stage 1 trains, so nothing is cached); each (frame, view) pair of
`views` (default: the dataset's RGB views) is one example. The VLM is the preset `cfg.model` of
omega0.models.vlm_config with the run's `model.*` overrides (fields of ActionVLMConfig, e.g.
model.image_size=96, typed when the config was resolved). LoRA (`lora=true`) trains only the
adapters and the new token rows (peft freezes the rest). Under torchrun the VLM is sharded
with FSDP2 (`fully_shard` on every decoder/vision block, then the root).

A Stage-1 checkpoint is the VLM's own directory (vlm_config.json, model.safetensors,
tokenizers, image processor) plus norm_stats.json; Stages 2-3 take it as vlm_checkpoint=DIR.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch

from omega0.data import DatasetMeta
from omega0.data.keys import IMAGE_EGO, IMAGE_EXO
from omega0.models.vlm import ActionVLM, get_vlm_config
from omega0.tokenizer.dataset import fit_from_dataset, load_stats
from omega0.tokenizer.fast import FastTokenizer
from omega0.training.config import TrainConfig
from omega0.training.data import build_mixture, collate, merged_norm_stats
from omega0.training.trainer import Recipe

log = logging.getLogger(__name__)


def _tokenizer_and_stats(cfg: TrainConfig, roots: list[str], horizon: int):
    if cfg.fast_tokenizer:
        tok = FastTokenizer.load(cfg.fast_tokenizer)
        stats = load_stats(cfg.fast_tokenizer, tok) or merged_norm_stats(roots)
        return tok, stats
    log.info("stage1: no fast_tokenizer given; fitting one on %s", roots)
    return fit_from_dataset(roots, horizon=horizon, vocab_size=512 if cfg.name == "tiny" else 1024,
                            max_chunks=2000 if cfg.name == "tiny" else 50_000, seed=cfg.seed)


def stage1_recipe(cfg: TrainConfig) -> Recipe:
    roots = [str(r) for r in cfg.datasets]
    if not roots:
        raise ValueError("stage1 needs a dataset: --dataset DIR")
    horizon = 25
    tok, norm = _tokenizer_and_stats(cfg, roots, horizon)
    horizon = int(tok.config.horizon)
    overrides = {"lora_rank": cfg.lora_rank if cfg.lora else 0}
    if cfg.vlm_backbone:
        overrides["backbone_dir"] = str(cfg.vlm_backbone)
    vcfg = get_vlm_config(cfg.model, **{**overrides, **dict(cfg.model_overrides)})  # model.* (typed) win

    def build():
        torch.manual_seed(cfg.init_seed)
        vlm = ActionVLM.build(vcfg, tok)
        vlm.check_norm_stats(norm)
        return vlm

    views = tuple(cfg.views)
    if not views:
        have = DatasetMeta.load(roots[0]).views
        views = tuple(v for v in (IMAGE_EGO, IMAGE_EXO) if v in have) or tuple(have[:1])
    mix = build_mixture(roots, views=views, horizon=horizon, future_frames=0, norm_stats=norm,
                        val_episodes=cfg.val_episodes, caches=None, load_future=False)

    def save(model, d: Path) -> None:
        model.save_pretrained(d)
        norm.save(Path(d) / "norm_stats.json")

    validate_extra = None
    if cfg.val_generate_tokens:
        cap = None if cfg.val_generate_tokens < 0 else cfg.val_generate_tokens

        def validate_extra(model, batch):
            return model.evaluate_actions(batch, max_new_tokens=cap)

    return Recipe(
        build_model=build, load_model=lambda d: ActionVLM.from_pretrained(d), save_model=save,
        train_dataset=mix.train, sizes=mix.sizes, weights=tuple(cfg.dataset_weights) or None,
        val_dataset=mix.val, collate=collate, validate_extra=validate_extra,
        frozen=cfg.spec.frozen, strategy="fsdp",
        # L_vlm is a mean over the rank's target tokens: weight ranks by their token counts
        loss_count=lambda metrics, batch: metrics["target_tokens"] * len(batch["task"]),
        describe={"norm_stats_fingerprint": norm.fingerprint(), "views": list(views),
                  "vlm_config": {k: getattr(vcfg, k) for k in ("image_size", "feature_tokens", "lora_rank")}},
    )
