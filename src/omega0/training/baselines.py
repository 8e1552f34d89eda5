"""The baselines (ACT, Diffusion Policy) as trainer recipes: `omega0 train stage3 --policy act|dp`.

The same trainer, optimizer, schedule, EMA, checkpoints and data as ω-0's stages, so that
only the policy differs:

    model     omega0.models.baselines: preset `cfg.model` ("tiny" | "sim" | "full") of the
              chosen baseline, with `model.FIELD=value` overrides (model.kl_weight=1,
              model.backbone.widths=32,64,128,256, model.diffusion.sample_steps=16 ...)
    data      the run's datasets, normalized with their merged NormStats (saved with the
              checkpoint); every item is one frame: its raw camera image of `model.view`
              (no feature cache is read: the baselines train their own image encoder), the
              normalized state and the normalized action chunk a[t : t+H] with its padding
    weights   random (init_seed), or `init_from=DIR`: a saved checkpoint of the same baseline
    validate  the loss terms and the MSE of sampled chunks against the data's chunks

ω-0-only settings (`vlm_checkpoint`, `vision_init`) are refused; `rtc` and `lambda_video`
do not apply and are ignored (said once in the log).
"""

from __future__ import annotations

import logging

import torch

from omega0.models.baselines import get_baseline_config, load_baseline, make_baseline
from omega0.models.diagnostics import sampled_action_mse
from omega0.training.config import TrainConfig
from omega0.training.data import build_mixture, collate, merged_norm_stats
from omega0.training.trainer import Recipe

log = logging.getLogger(__name__)


def baseline_model_config(cfg: TrainConfig, base=None):
    """The baseline's config: preset `cfg.model` (or `base`) + `model.*` overrides."""
    mc = base if base is not None else get_baseline_config(cfg.policy, cfg.model)
    return mc.replace(**dict(cfg.model_overrides)) if cfg.model_overrides else mc


def build_baseline(cfg: TrainConfig, norm_stats):
    """A fresh baseline (seeded by init_seed), or one initialized from `init_from`."""
    torch.manual_seed(cfg.init_seed)
    if cfg.init_from:
        src = load_baseline(cfg.init_from)
        if src.kind != cfg.policy:
            raise ValueError(f"init_from={cfg.init_from} holds a {src.kind!r} policy, not a {cfg.policy!r} one")
        policy = make_baseline(cfg.policy, baseline_model_config(cfg, base=src.config), norm_stats)
        missing, unexpected = policy.load_state_dict(src.state_dict(), strict=False)
        if missing or unexpected:
            raise ValueError(f"init_from={cfg.init_from}: weights do not fit the model "
                             f"(missing {missing[:5]}, unexpected {unexpected[:5]})")
        log.info("initialized from %s", cfg.init_from)
        return policy
    return make_baseline(cfg.policy, baseline_model_config(cfg), norm_stats)


def baseline_recipe(cfg: TrainConfig) -> Recipe:
    roots = [str(r) for r in cfg.datasets]
    if not roots:
        raise ValueError(f"{cfg.stage} --policy {cfg.policy} needs a dataset: pass --dataset DIR (repeat to mix "
                         "several)")
    for name in ("vlm_checkpoint", "vision_init"):
        if getattr(cfg, name):
            raise ValueError(f"{name}= is a setting of the ω-0 policy; the {cfg.policy} baseline does not use it")
    log.info("%s baseline: raw camera frames, its own image encoder (no feature cache; rtc and lambda_video "
             "do not apply)", cfg.policy)
    norm = merged_norm_stats(roots)
    first = {"policy": build_baseline(cfg, norm)}
    mc = first["policy"].config
    if cfg.views and tuple(cfg.views) != (mc.view,):
        raise ValueError(f"the {cfg.policy} baseline reads one camera, model.view={mc.view!r}; "
                         f"views={','.join(cfg.views)} does not match (set model.view=... instead)")
    mix = build_mixture(roots, views=(mc.view,), horizon=mc.horizon, future_frames=0, norm_stats=norm,
                        val_episodes=cfg.val_episodes, caches=None, load_future=False)

    def build():
        return first.pop("policy") if "policy" in first else build_baseline(cfg, norm)

    def validate_extra(model, batch):
        model.reset()  # no temporal-ensembling history across validation batches
        try:
            return {"action_mse": sampled_action_mse(model, batch)}
        finally:
            model.reset()

    return Recipe(
        build_model=build,
        load_model=load_baseline,
        save_model=lambda model, d: model.save_pretrained(d),
        train_dataset=mix.train, sizes=mix.sizes,
        weights=tuple(cfg.dataset_weights) or None,
        val_dataset=mix.val, collate=collate, validate_extra=validate_extra,
        frozen=(), strategy="ddp",
        describe={"norm_stats_fingerprint": norm.fingerprint(), "policy": cfg.policy,
                  "model_config": mc.to_dict(), "views": [mc.view]},
    )
