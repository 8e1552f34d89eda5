"""`omega0 eval offline`: does a checkpoint use its observation? Diagnostics on a dataset's frames.

    omega0 eval offline --checkpoint RUN/step-00004000 --dataset data/pick --samples 4 --json

On the training episodes and on the held-out ones (the trainer holds out the LAST
`val_episodes` of the dataset, read from the checkpoint's trainer_state.json, default 1), or
on the episodes `--episodes` names (still reported by group), for the latent and the hand
dims separately: the x0 error by timestep, the x0 error at high noise (the part that can
only come from the observation), the sampled-chunk and mean-of-N-samples MSE, and the
predict-the-mean and hold-last baselines (see omega0.models.diagnostics). Features come
from the dataset's caches when they match the checkpoint's encoders, else the encoders run
on the raw frames. Each frame is seen through the view the policy uses for its task.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from torch.utils.data import DataLoader, Subset

from omega0.data import DatasetMeta
from omega0.models import Omega0Policy
from omega0.models.diagnostics import evaluate
from omega0.models.diffusion import check_noise_scale, policy_noise_scale
from omega0.training.cache import CacheError
from omega0.training.checkpoint import resolve_checkpoint
from omega0.training.data import (
    FINGERPRINT_TO_CACHE,
    CacheSet,
    FrameViewDataset,
    collate,
    episode_frames,
    split_episodes,
)

log = logging.getLogger(__name__)

GROUP_NAMES = {"train": "train", "held_out": "held-out"}


# ------------------------------------------------------------------------------ inputs
def checkpoint_val_episodes(ckpt: Path, default: int = 1) -> int:
    """The `val_episodes` the checkpoint was trained with (trainer_state.json or the run's train_config.json)."""
    for f in (ckpt / "trainer_state.json", ckpt.parent / "train_config.json"):
        try:
            cfg = json.loads(f.read_text()).get("train_config", {})
        except (OSError, json.JSONDecodeError):
            continue
        if "val_episodes" in cfg:
            return int(cfg["val_episodes"])
    return default


def episode_groups(num_episodes: int, val_episodes: int, episodes: list[int] | None) -> dict[str, list[int]]:
    """{"train": [...], "held_out": [...]}: the trainer's split, restricted to `episodes` if given."""
    train, held = split_episodes(num_episodes, val_episodes, "dataset")
    if episodes is not None:
        bad = [e for e in episodes if not 0 <= e < num_episodes]
        if bad:
            raise ValueError(f"episodes {bad} are not in the dataset (it has {num_episodes}: 0..{num_episodes - 1})")
        train = [e for e in train if e in episodes]
        held = [e for e in held if e in episodes]
    return {k: v for k, v in (("train", train), ("held_out", held)) if v}


def open_caches(policy, root: Path):
    """The dataset's caches of the features the diagnostics read (image, text, vlm), or None."""
    fps = {FINGERPRINT_TO_CACHE[k]: v for k, v in policy.encoder_fingerprints().items() if k != "future"}
    try:
        return CacheSet(fps, policy.config.future_frames).open(root)
    except CacheError as exc:
        log.info("no usable caches, the encoders run on raw frames: %s", str(exc).splitlines()[0])
        return None


def group_dataset(policy, root: Path, episodes: list[int], caches):
    """The frames of `episodes`, each through the view the policy uses for its task."""
    mc = policy.config
    meta = DatasetMeta.load(root)
    views = tuple(sorted({mc.view_for_task(str(meta.episodes[e]["task"])) for e in episodes}))
    return FrameViewDataset(root, episode_frames(meta, episodes), views, horizon=mc.horizon,
                            future_frames=mc.future_frames, norm_stats=policy.norm_stats, caches=caches,
                            load_future=False, task_view=mc.view_for_task)


def group_batches(dataset, batches: int, batch_size: int, seed: int):
    """`batches` batches of distinct frames drawn with `seed` (all frames for batches=0), in frame order."""
    n = len(dataset)
    take = n if batches <= 0 else min(n, batches * batch_size)
    idx = np.sort(np.random.default_rng(seed).permutation(n)[:take])
    return DataLoader(Subset(dataset, idx.tolist()), batch_size=batch_size, shuffle=False, collate_fn=collate)


# ------------------------------------------------------------------------------ the report
def offline_report(policy, root: str | Path, groups: dict[str, list[int]], *, batches: int = 4,
                   batch_size: int = 32, samples: int = 4, seed: int = 0, timesteps=None,
                   use_cache: bool = True, noise_scale: float = 1.0) -> dict:
    """{"features": "cache" | "raw", "groups": {group: {"episodes", **diagnostics.evaluate(...)}}}."""
    root = Path(root)
    caches = open_caches(policy, root) if use_cache else None
    out = {"features": "cache" if caches is not None else "raw", "groups": {}}
    for name, eps in groups.items():
        ds = group_dataset(policy, root, eps, caches)
        res = evaluate(policy, group_batches(ds, batches, batch_size, seed), seed=seed, timesteps=timesteps,
                       samples=samples, noise_scale=noise_scale)
        res["x0_by_timestep"] = {str(t): v for t, v in res.get("x0_by_timestep", {}).items()}
        out["groups"][name] = {"episodes": eps, **res}
    return out


ROWS = (("x0_high_noise", "x0 at high noise (t >= 0.9 T)"), ("sampled_chunk", "sampled chunk"),
        ("mean_of_samples", "mean of N samples"), ("baseline_mean", "baseline: predict the mean"),
        ("baseline_hold_last", "baseline: hold a_t"))


def format_table(report: dict) -> str:
    groups = report["groups"]
    cols = [(g, d) for g in groups for d in ("latent", "hand")]
    head = ["metric (MSE, normalized)"] + [f"{GROUP_NAMES.get(g, g)} {d}" for g, d in cols]
    rows = []
    ts = next(iter(groups.values())).get("x0_by_timestep", {}) if groups else {}
    for t in ts:
        rows.append([f"x0 at t={t}"] + [f"{groups[g]['x0_by_timestep'][t][d]:.4f}" for g, d in cols])
    for key, label in ROWS:
        if all(key in groups[g] for g in groups):
            rows.append([label] + [f"{groups[g][key][d]:.4f}" for g, d in cols])
    rows.append(["valid frames"] + [str(groups[g]["frames"]) for g, _ in cols])
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]

    def line(r):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))

    eps = "; ".join(f"{GROUP_NAMES.get(g, g)} episodes {_ranges(groups[g]['episodes'])}" for g in groups)
    title = (f"{report['checkpoint']} on {report['dataset']} ({eps}; features from {report['features']}, "
             f"{report['samples']} samples at temperature {report['noise_scale']:g}, seed {report['seed']})")
    return "\n".join([title, line(head), line(["-" * w for w in widths]), *map(line, rows)])


def _ranges(eps: list[int]) -> str:
    if len(eps) > 2 and eps == list(range(eps[0], eps[-1] + 1)):
        return f"{eps[0]}-{eps[-1]}"
    return ",".join(map(str, eps))


def diagnose(checkpoint: str | Path, dataset: str | Path, *, episodes: list[int] | None = None,
             val_episodes: int | None = None, batches: int = 4, batch_size: int = 32, samples: int = 4,
             timesteps: list[int] | None = None, seed: int = 0, noise_scale: float | None = None,
             use_cache: bool = True, device: str = "cpu") -> dict:
    """The report of `omega0 eval offline`: the checkpoint (or a run's latest step) on the dataset's train and
    held-out episodes (val_episodes: the checkpoint's own by default), or on `episodes`; noise_scale defaults to
    the checkpoint's sample_noise_scale. Raises CheckpointError, CacheError, ValueError, ... on bad inputs."""
    ckpt = resolve_checkpoint(checkpoint)
    policy = Omega0Policy.from_pretrained(ckpt).to(device)
    if getattr(policy, "kind", None) in ("act", "dp"):
        raise ValueError(f"{ckpt} holds the {policy.kind} baseline; eval offline diagnoses ω-0 policies "
                         "(evaluate a baseline with `omega0 eval rollout --policy checkpoint`)")
    val = val_episodes if val_episodes is not None else checkpoint_val_episodes(ckpt)
    meta = DatasetMeta.load(dataset)
    groups = episode_groups(meta.num_episodes, val, episodes)
    if not groups:
        raise ValueError("no episode to evaluate")
    scale = check_noise_scale(policy_noise_scale(policy, noise_scale), "--noise-scale")
    report = {"checkpoint": str(ckpt), "dataset": str(dataset), "val_episodes": val,
              "seed": seed, "samples": samples, "noise_scale": scale}
    report.update(offline_report(policy, dataset, groups, batches=batches, batch_size=batch_size, samples=samples,
                                 seed=seed, timesteps=timesteps, use_cache=use_cache, noise_scale=scale))
    return report
