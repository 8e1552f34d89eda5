"""The steps of a table's run, each replaceable (tests): collect demonstrations, resolve and train a row's
run, evaluate a checkpoint; and what the steps share (a row's config and its hash, the feature caches)."""

from __future__ import annotations

import csv
import hashlib
import json
import logging
from dataclasses import replace
from pathlib import Path

from omega0.data.format import DatasetMeta
from omega0.eval.bench.tables import Bench, Row, Scale
from omega0.eval.rollout import RolloutConfig, run_trials
from omega0.sim.assets import shipped_vision_dir
from omega0.sim.collect import CollectConfig, collect, describe_summary
from omega0.training.baselines import baseline_model_config
from omega0.training.cache import CacheError, FeatureCache, build_cache, policy_cache_spec
from omega0.training.checkpoint import CheckpointError, latest_checkpoint
from omega0.training.config import resolve_config
from omega0.training.data import FINGERPRINT_TO_CACHE, merged_norm_stats
from omega0.training.recipes import build_policy, make_recipe, model_config, resolve_views
from omega0.training.trainer import Trainer

log = logging.getLogger(__name__)

STATUS_FILE = "trial_status.csv"


def collect_task(task: str, root: Path, scale: Scale, workers: int) -> None:
    """The scale's demonstrations of `task` into `root` (what `omega0 sim collect` records)."""
    cfg = CollectConfig(task=task, episodes=scale.episodes, workers=workers, seed=scale.collect_seed,
                        replay_check=not scale.action_noise, action_noise=scale.action_noise)
    summary = collect(root, cfg)
    print(describe_summary(summary, root))
    if summary["kept"] <= 0:
        raise RuntimeError(f"collecting {task} into {root} kept no episode (see the messages above)")


def latest(run_dir: Path) -> tuple[Path | None, int]:
    """(newest checkpoint, its step), or (None, 0)."""
    try:
        ckpt = latest_checkpoint(run_dir)
    except CheckpointError:
        return None, 0
    return ckpt, int(json.loads((ckpt / "trainer_state.json").read_text())["step"])


def train_run(cfg, run_dir: Path) -> Path:
    """Train one run to cfg.steps (resuming its newest checkpoint); that checkpoint."""
    ckpt, _ = latest(run_dir)
    res = Trainer(cfg, make_recipe(cfg), run_dir).fit(resume=run_dir if ckpt is not None else None)
    if res.interrupted:
        raise KeyboardInterrupt(f"training of {run_dir} stopped at step {res.step}; run the command again to resume")
    return latest_checkpoint(run_dir)


def evaluate_checkpoint(checkpoint: Path, tasks: tuple[str, ...], trials: int, seed: int, out: Path, scale: Scale,
              video: bool, workers: int) -> tuple[list, list[dict]]:
    """The trials, and those the safety guard stopped or that crashed ({"task", "trial", "reason"})."""
    cfg = RolloutConfig(policy="checkpoint", tasks=tasks, trials=trials, seed=seed, checkpoint=str(checkpoint),
                        out=str(out), max_steps=scale.max_steps, video=video)
    results, extras = run_trials(cfg, progress=False, workers=workers)
    stopped = [{"task": task, "trial": trial, "reason": reason}
               for task, ex in extras.items() for trial, reason in ex["stopped"]]
    return results, stopped


def read_stopped(path: Path) -> list[dict]:
    """The stopped trials of a trial_status.csv ([] when there is none: an evaluation that predates it)."""
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{"task": r["task"], "trial": int(r["trial"]), "reason": r["reason"]}
                for r in csv.DictReader(f) if r.get("status") != "ok"]


def row_config(bench: Bench, row: Row, roots: list[str], stage: str = "stage3", init_from: str | None = None):
    """The row's TrainConfig: the scale's recipe + the row's switches (`stage2`: its pre-training run
    on its pre-training sources; `init_from`: the Stage-2 checkpoint its Stage 3 starts from)."""
    s = bench.scale
    steps = s.steps
    if stage == "stage2":
        roots = [d for src in row.pretrain for d in bench.pretrain[src]]
        steps = s.pretrain_steps or s.steps
    overrides = [f"datasets={','.join(roots)}", f"steps={steps}", f"batch_size={s.batch_size}", *s.train,
                 *row.overrides]
    if init_from is not None:
        overrides.append(f"init_from={init_from}")
    if row.policy == "omega0":
        overrides += [*s.omega0, "build_caches=true"]
        vision = shipped_vision(s.preset)
        if vision and "model.image_encoder=wan" not in row.overrides:
            overrides.append(f"vision_init={vision}")
    return resolve_config(s.preset, stage, overrides)


def pretrain_run(bench: Bench, row: Row, roots: list[str]):
    """(Stage-2 config, its run directory, the checkpoint its Stage 3 starts from) of a pre-trained row."""
    cfg = row_config(bench, row, roots, stage="stage2")
    run_dir = bench.out / "runs" / config_hash(cfg)
    return cfg, run_dir, run_dir / f"step-{cfg.steps:08d}"


def check_no_task_leakage(pretrain_roots, roots) -> None:
    """The paper keeps its evaluation tasks out of the pre-training pool: no instruction of a
    pre-training robot dataset may be one of the evaluated datasets'."""
    evaluated = {t for r in roots for t in DatasetMeta.load(r).tasks}
    for r in pretrain_roots:
        shared = sorted(evaluated & set(DatasetMeta.load(r).tasks))
        if shared:
            raise ValueError(f"{r}: pre-training data holds evaluated instructions {shared[:3]}; the paper excludes "
                             "the evaluation tasks from the Stage-2 pool")


def shipped_vision(preset: str) -> str | None:
    if preset != "sim":
        return None
    d = shipped_vision_dir()
    return str(d) if d.is_dir() else None


def config_hash(cfg, instructions=None) -> str:
    """Of the resolved training and model configs: rows that build the same run share it. Given the
    data's `instructions`, an ω-0 row's view mode counts only by the view it picks for each (on
    tasks where Omni picks the ego view, ω-0 Omni trains and acts as ω-0 Ego does)."""
    d = cfg.to_dict()
    d.pop("model_overrides")
    if cfg.policy == "omega0":
        mc = model_config(cfg)
        d["model_config"] = mc.to_dict()
        if instructions is not None:
            for name in ("view_mode", "task_views", "default_view"):
                d["model_config"].pop(name)
            d["views"] = {i: mc.view_for_task(i) for i in sorted(instructions)}
    else:
        d["model_config"] = baseline_model_config(cfg).to_dict()
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:12]


def ensure_caches(configs, roots: list[str]) -> None:
    """Feature caches of every ω-0 row, each holding the views of all rows that read it (an Ego
    and an Omni row share their encoders' caches; `build_caches` alone would build the first
    row's views only)."""
    norm = merged_norm_stats(roots)
    need: dict[tuple[str, str], tuple[object, set]] = {}
    for cfg in configs:
        # the encoders are frozen and built alike with or without a Stage-2 start (which may not exist yet)
        policy = build_policy(replace(cfg, init_from=None), norm)
        views = resolve_views(cfg, policy.config)[0]
        for k, fp in policy.encoder_fingerprints().items():
            entry = need.setdefault((FINGERPRINT_TO_CACHE[k], fp), (policy, set()))
            entry[1].update(views)
    for (name, fp), (policy, views) in need.items():
        for root in roots:
            try:
                have = FeatureCache(root, name, fp, policy.config.future_frames).views
            except CacheError:
                have = None
            if have is not None and (name == "t5" or views <= set(have)):
                continue
            log.info("%s: building the '%s' cache for views %s", root, name, sorted(views))
            build_cache(root, policy_cache_spec(policy, name, tuple(sorted(views))), overwrite=True, progress=False)
