"""The three stages as trainer recipes: which model, which data, what is frozen, how to save.

    stage1  omega0.models.vlm.ActionVLM (the Stage-1 action VLM): next-token loss on FAST
            tokens of the normalized action chunk; raw images; FSDP2 when distributed.
    stage2  Omega0Policy with use_rtc=False: L_action + λ_video L_video; frozen encoders
            (`encoders.*`) never train and, with use_cache=true, never run (cached features).
    stage3  Omega0Policy with use_rtc=True (training-time RTC), initialized from a Stage-2
            checkpoint (init_from); validation adds the MSE of sampled action chunks.

Norm stats: the run's datasets' statistics merged (NormStats.merge) — for Stage 3 too, so
a fine-tuned policy carries the statistics of the robot data it is deployed on.
"""

from __future__ import annotations

import dataclasses
import logging
import shlex
from pathlib import Path

import torch

from omega0.data.format import DatasetMeta
from omega0.data.keys import IMAGE_EGO
from omega0.models import Omega0Policy, get_config
from omega0.models.diagnostics import mean_baseline, sampled_action_mse, x0_error_high_noise
from omega0.overrides import format_value
from omega0.training.baselines import baseline_recipe
from omega0.training.cache import CacheError, FeatureCache, build_cache, policy_cache_spec
from omega0.training.config import TrainConfig
from omega0.training.data import FINGERPRINT_TO_CACHE, CacheSet, build_mixture, collate, merged_norm_stats
from omega0.training.stage1 import stage1_recipe
from omega0.training.trainer import Recipe
from omega0.training.vision import load_vision_init

log = logging.getLogger(__name__)


def model_config(cfg: TrainConfig, base=None):
    """The policy's Omega0Config for this run: preset (or `base`) + stage settings + model.* overrides
    (typed already; one replace, so each field is validated once)."""
    mc = base if base is not None else get_config(cfg.model)
    kw = {"lambda_video": cfg.lambda_video, "use_rtc": cfg.stage == "stage3" and cfg.rtc}
    if cfg.vlm_checkpoint:
        kw["encoders.vlm.source"] = "action_vlm"
        kw["encoders.vlm.path"] = str(cfg.vlm_checkpoint)
    return mc.replace(**{**kw, **dict(cfg.model_overrides)})


def cache_command_suffix(cfg: TrainConfig) -> str:
    """What `omega0 cache build` needs to rebuild exactly this run's encoders."""
    s = f" --config {cfg.name}"
    if cfg.init_from:
        s += f" --checkpoint {cfg.init_from}"
    if cfg.vlm_checkpoint:
        s += f" vlm_checkpoint={cfg.vlm_checkpoint}"
    if cfg.vision_init:
        s += f" vision_init={cfg.vision_init}"
    if cfg.init_seed:
        s += f" init_seed={cfg.init_seed}"
    for key, value in cfg.model_overrides:
        s += " " + shlex.quote(f"model.{key}={format_value(value)}")
    return s


def build_policy(cfg: TrainConfig, norm_stats):
    """The policy to train: fresh (seeded by init_seed) or initialized from `init_from`."""
    torch.manual_seed(cfg.init_seed)  # random-init frozen encoders must match their caches
    if cfg.init_from:
        src = Omega0Policy.from_pretrained(cfg.init_from)
        mc = model_config(cfg, base=src.config)
        policy = Omega0Policy(mc, norm_stats)
        missing, unexpected = policy.load_state_dict(src.state_dict(), strict=False)
        if missing or unexpected:
            raise ValueError(f"init_from={cfg.init_from}: weights do not fit the Stage-{cfg.stage[-1]} model "
                             f"(missing {missing[:5]}, unexpected {unexpected[:5]})")
        log.info("initialized from %s", cfg.init_from)
        return policy
    if cfg.stage == "stage3":
        log.warning("stage3 without init_from (a Stage-2 checkpoint): the policy starts from random weights")
    policy = Omega0Policy(model_config(cfg), norm_stats)
    if cfg.vision_init:
        if policy.encoders.vjepa is None or policy.config.encoders.vjepa.path:
            raise ValueError("vision_init= needs a random-init V-JEPA image encoder (image_encoder='vjepa', no "
                             "vjepa.path)")

        load_vision_init(policy.encoders.vjepa, cfg.vision_init)
        log.info("V-JEPA weights from %s", cfg.vision_init)
    return policy


def resolve_views(cfg: TrainConfig, mc) -> tuple[tuple[str, ...], object]:
    """(views, per-task view function or None): explicit cfg.views, or the model's view mode. In
    omni mode, the views its datasets' task strings pick (all of them where a dataset cannot say)."""
    if cfg.views:
        return tuple(cfg.views), None
    if mc.view_mode == "ego":
        return (IMAGE_EGO,), None

    try:
        tasks = {t for root in cfg.datasets for t in DatasetMeta.load(root).tasks}
    except (OSError, ValueError, KeyError):
        tasks = set()
    views = {mc.view_for_task(t) for t in tasks} or {mc.default_view, *(v for _, v in mc.task_views)}
    return tuple(sorted(views)), mc.view_for_task


def policy_recipe(cfg: TrainConfig) -> Recipe:
    """Stages 2 and 3."""
    roots = [str(r) for r in cfg.datasets]
    if not roots:
        raise ValueError(f"{cfg.stage} needs a dataset: pass --dataset DIR (repeat to mix several)")
    norm = merged_norm_stats(roots)
    first = {"policy": build_policy(cfg, norm)}
    policy = first["policy"]
    mc = policy.config
    fps = policy.encoder_fingerprints()
    caches = None
    if cfg.use_cache:
        caches = CacheSet({FINGERPRINT_TO_CACHE[k]: v for k, v in fps.items()}, mc.future_frames,
                          cache_command_suffix(cfg))
    views, task_view = resolve_views(cfg, mc)
    if caches is not None and cfg.build_caches:
        import os  # lazy: os only here

        if int(os.environ.get("WORLD_SIZE", "1")) > 1:  # every rank would write the same cache
            raise ValueError("build_caches=true is single-process only; build the caches first with "
                             f"`omega0 cache build --dataset DIR --encoder all{cache_command_suffix(cfg)}`")
        build_missing_caches(policy, roots, views, caches)
    mix = build_mixture(roots, views=views, horizon=mc.horizon, future_frames=mc.future_frames, norm_stats=norm,
                        val_episodes=cfg.val_episodes, caches=caches, load_future=mc.use_video_queries,
                        task_view=task_view)

    def build():
        return first.pop("policy") if "policy" in first else build_policy(cfg, norm)

    def validate_extra(model, batch):
        """The conditional part, visible from the first validation: x0 at high noise (latent dims)
        against predicting the mean; a DiT that ignores its observation scores the baseline."""
        out = {"x0_high_noise": x0_error_high_noise(model, batch, generator=torch.Generator().manual_seed(0))["latent"],
               "baseline_mean": mean_baseline(model, batch)["latent"]}
        if cfg.stage == "stage3":
            out["action_mse"] = sampled_action_mse(model, batch)
        return out

    return Recipe(
        build_model=build,
        load_model=Omega0Policy.from_pretrained,
        save_model=lambda model, d: model.save_pretrained(d),
        train_dataset=mix.train, sizes=mix.sizes,
        weights=tuple(cfg.dataset_weights) or None,
        val_dataset=mix.val, collate=collate, validate_extra=validate_extra,
        frozen=cfg.spec.frozen, strategy="ddp",
        describe={"norm_stats_fingerprint": norm.fingerprint(), "encoder_fingerprints": fps,
                  "model_config": mc.to_dict(), "views": list(views)},
    )


def build_missing_caches(policy, roots, views, caches: CacheSet) -> None:
    """Build every cache `caches` names that a dataset lacks (build_caches=true)."""
    for root in roots:
        for name, fp in caches.fingerprints.items():
            try:
                FeatureCache(root, name, fp, caches.future_frames)
            except CacheError:
                log.info("%s: building the missing '%s' cache", root, name)
                build_cache(root, policy_cache_spec(policy, name, tuple(views)), overwrite=True)


@torch.no_grad()
def vlm_recipe(cfg: TrainConfig) -> Recipe:
    """Stage 1: the whole-body action VLM on FAST tokens (omega0.models.vlm.ActionVLM)."""
    return stage1_recipe(cfg)


def make_recipe(cfg: TrainConfig) -> Recipe:
    if cfg.spec.model == "vlm":
        return vlm_recipe(cfg)
    if cfg.policy != "omega0":
        return baseline_recipe(cfg)
    return policy_recipe(cfg)


def with_datasets(cfg: TrainConfig, datasets) -> TrainConfig:
    return dataclasses.replace(cfg, datasets=tuple(str(Path(d)) for d in datasets)) if datasets else cfg
