"""Training data: a weighted mixture of ω-HOME datasets, held-out episodes, cached features.

    mix = build_mixture(roots, views=..., horizon=25, future_frames=8, norm_stats=merged,
                        val_episodes=1, caches=policy_caches)   # or caches=None: raw frames
    mix.train, mix.val        torch Datasets of (frame, view) items
    mix.sizes                 items per member dataset (for MixtureSampler's weights)

An item is the `OmegaDataset` frame (normalized state and action chunk, `action_is_pad`,
task, indices) plus `view` (0 ego, 1 exo, 2 exo_depth) and either
  - the raw view: `view_key`'s image and, when the video branch needs it, its future frames
    (`future.<view_key>`, `future_is_pad`) — the policy then runs its frozen encoders, or
  - the cached features (`features.image`, `features.text` + mask, `features.future` + mask,
    `features.vlm`) read from `DATASET/cache/...`: no image is decoded, no encoder runs.
Missing or stale caches raise `CacheError` with the command that builds them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import ConcatDataset, Dataset

from omega0.data import DatasetMeta, NormStats, OmegaDataset
from omega0.training.cache import FeatureCache, view_index

log = logging.getLogger(__name__)

# policy.encoder_fingerprints() names -> cache encoder names
FINGERPRINT_TO_CACHE = {"image": "vjepa", "text": "t5", "future": "wan", "vlm": "vlm"}
CACHE_TO_FINGERPRINT = {v: k for k, v in FINGERPRINT_TO_CACHE.items()}


def split_episodes(num_episodes: int, val_episodes: int, where: str) -> tuple[list[int], list[int]]:
    """The last `val_episodes` episodes are held out (never trained on)."""
    if val_episodes >= num_episodes:
        if val_episodes == 0:
            return list(range(num_episodes)), []
        raise ValueError(f"{where}: val_episodes={val_episodes} would hold out all {num_episodes} episodes")
    n_train = num_episodes - val_episodes
    return list(range(n_train)), list(range(n_train, num_episodes))


def episode_frames(meta, episodes: list[int]) -> np.ndarray:
    out = [np.arange(int(meta.episodes[e]["dataset_from_index"]), int(meta.episodes[e]["dataset_to_index"]))
           for e in episodes]
    return np.concatenate(out).astype(np.int64) if out else np.zeros(0, np.int64)


@dataclass(frozen=True)
class CacheSet:
    """The caches a policy needs: {cache encoder name: fingerprint}, and how to name the command."""

    fingerprints: dict
    future_frames: int
    command_suffix: str = ""  # e.g. " --config sim" so the error prints the exact build command

    def open(self, root: str | Path) -> dict[str, FeatureCache]:
        return {name: FeatureCache(root, name, fp, self.future_frames, self.command_suffix)
                for name, fp in sorted(self.fingerprints.items())}


class FrameViewDataset(Dataset):
    """(frame, view) items of one dataset; raw frames or cached features (see module docstring)."""

    def __init__(self, root: str | Path, frames: np.ndarray, views: tuple[str, ...], *, horizon: int,
                 future_frames: int, norm_stats, caches: dict[str, FeatureCache] | None,
                 load_future: bool, embodiment=None, task_view=None) -> None:
        self.root, self.frames, self.views = Path(root), np.asarray(frames, dtype=np.int64), tuple(views)
        self.caches = caches
        if caches is not None:
            self.base = {None: OmegaDataset(root, horizon=horizon, future_frames=0, views=(),
                                            norm_stats=norm_stats, load_future=False, embodiment=embodiment)}
            for name, c in caches.items():
                if name != "t5":
                    missing = [v for v in self.views if v not in c.views]
                    if missing:
                        raise ValueError(f"{c.dir}: views {missing} are not cached (cached: {list(c.views)}); "
                                         f"rebuild with:\n    {c.command} --overwrite")
        else:
            self.base = {v: OmegaDataset(root, horizon=horizon, future_frames=future_frames, views=(v,),
                                         norm_stats=norm_stats, load_future=load_future, embodiment=embodiment)
                         for v in self.views}
        self.meta = next(iter(self.base.values())).meta
        self.frame_view = None  # per-task view (omni mode): one item per frame, its task's view
        if task_view is not None:
            ends = np.array([int(e["dataset_to_index"]) for e in self.meta.episodes])
            eps = np.searchsorted(ends, self.frames, side="right")
            per_ep = [task_view(str(e["task"])) for e in self.meta.episodes]
            self.frame_view = [per_ep[e] for e in eps]

    def __len__(self) -> int:
        return len(self.frames) * (1 if self.frame_view is not None else len(self.views))

    def __getitem__(self, j: int) -> dict:
        if self.frame_view is not None:
            frame, view = int(self.frames[j]), self.frame_view[j]
        else:
            f, v = divmod(int(j), len(self.views))
            frame, view = int(self.frames[f]), self.views[v]
        if self.caches is None:
            item = self.base[view][frame]
        else:
            item = self.base[None][frame]
            for name, cache in self.caches.items():
                item.update(cache.text(item["task"]) if name == "t5" else cache.row(frame, view))
        item["view"] = torch.tensor(view_index(view), dtype=torch.long)
        return item


@dataclass
class Mixture:
    train: Dataset
    val: Dataset | None
    sizes: list[int]
    members: list[FrameViewDataset]


def build_mixture(roots: list[str] | tuple[str, ...], *, views: tuple[str, ...], horizon: int, future_frames: int,
                  norm_stats, val_episodes: int, caches: CacheSet | None, load_future: bool = True,
                  embodiment=None, task_view=None) -> Mixture:
    """One FrameViewDataset per root for training (and one for its held-out episodes)."""
    if not roots:
        raise ValueError("no dataset given: pass --dataset DIR (or datasets=DIR1,DIR2)")
    train, val = [], []
    for root in roots:
        meta = DatasetMeta.load(root, embodiment=embodiment)
        tr_eps, va_eps = split_episodes(meta.num_episodes, val_episodes, str(root))
        opened = caches.open(root) if caches is not None else None
        kw = dict(horizon=horizon, future_frames=future_frames, norm_stats=norm_stats, caches=opened,
                  load_future=load_future, embodiment=embodiment, task_view=task_view)
        train.append(FrameViewDataset(root, episode_frames(meta, tr_eps), views, **kw))
        if va_eps:
            val.append(FrameViewDataset(root, episode_frames(meta, va_eps), views, **kw))
        log.info("%s: %d train episodes, %d held out", root, len(tr_eps), len(va_eps))
    sizes = [len(d) for d in train]
    return Mixture(train=ConcatDataset(train), val=ConcatDataset(val) if val else None, sizes=sizes, members=train)


def merged_norm_stats(roots, embodiment=None):
    """NormStats of every dataset, merged exactly (count-weighted moments, global min/max)."""
    stats = [NormStats.from_dataset(r, embodiment=embodiment) for r in roots]
    return stats[0] if len(stats) == 1 else NormStats.merge(stats)


def collate(items: list[dict]) -> dict:
    """default_collate; raw view keys missing from some items (a batch mixing views) are
    zero-filled there — the policy reads each example's own view, chosen by its "view"."""
    keys = set().union(*(it.keys() for it in items))
    if "features.text" in keys:  # text caches of different datasets may be padded differently
        L = max(it["features.text"].shape[0] for it in items)
        items = [_pad_text(it, L) for it in items]
    partial = [k for k in keys if any(k not in it for it in items)]
    if partial:
        items = [dict(it) for it in items]
        for k in partial:
            like = next(it[k] for it in items if k in it)
            for it in items:
                if k not in it:
                    it[k] = torch.zeros_like(like)
    return torch.utils.data.default_collate(items)


def _pad_text(item: dict, L: int) -> dict:
    f, m = item["features.text"], item["features.text_mask"]
    if f.shape[0] == L:
        return item
    item = dict(item)
    item["features.text"] = torch.cat([f, f.new_zeros(L - f.shape[0], *f.shape[1:])])
    item["features.text_mask"] = torch.cat([m, m.new_zeros(L - m.shape[0])])
    return item
