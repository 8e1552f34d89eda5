"""Feature statistics: streamed moments that merge exactly, and meta/stats.json.

`RunningStats` keeps count, mean, M2 (sum of squared deviations), min and max per dimension
and merges two of them exactly (Chan et al.'s parallel update), so statistics of a dataset
are those of its episodes combined, and statistics of several datasets those of the union.
Quantiles (q01, q10, q50, q90, q99) are exact below `reservoir` rows and are estimated from a
uniform reservoir sample of rows above that (a documented approximation).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from omega0.data.format import QUANTILES, STATS_PATH, DatasetError, DatasetMeta
from omega0.data.validate import validate_dataset
from omega0.data.video import VideoReader
from omega0.fileio import atomic_write_json

log = logging.getLogger(__name__)

QUANTILE_NAMES = tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)


@dataclass
class RunningStats:
    """Exact streaming per-dimension count/mean/std/min/max (float64)."""

    dim: int
    count: int = 0
    mean: np.ndarray = field(default=None)  # type: ignore[assignment]
    m2: np.ndarray = field(default=None)  # type: ignore[assignment]
    min: np.ndarray = field(default=None)  # type: ignore[assignment]
    max: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.mean is None:
            self.mean = np.zeros(self.dim)
            self.m2 = np.zeros(self.dim)
            self.min = np.full(self.dim, np.inf)
            self.max = np.full(self.dim, -np.inf)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.dim)  # (N, D)
        if len(x) == 0:
            return
        other = RunningStats(self.dim, len(x), x.mean(0), ((x - x.mean(0)) ** 2).sum(0), x.min(0), x.max(0))
        self.merge_(other)

    def merge_(self, o: RunningStats) -> None:
        if o.dim != self.dim:
            raise ValueError(f"cannot merge statistics of {self.dim} and {o.dim} dimensions")
        if o.count == 0:
            return
        n = self.count + o.count
        delta = o.mean - self.mean
        self.m2 = self.m2 + o.m2 + delta**2 * self.count * o.count / n
        self.mean = self.mean + delta * o.count / n
        self.count = n
        self.min = np.minimum(self.min, o.min)
        self.max = np.maximum(self.max, o.max)

    @property
    def std(self) -> np.ndarray:
        """Population standard deviation (ddof=0), as LeRobot's stats."""
        return np.sqrt(np.maximum(self.m2 / max(self.count, 1), 0.0))

    @classmethod
    def from_moments(cls, count: int, mean, std, min, max) -> RunningStats:
        mean = np.asarray(mean, dtype=np.float64).reshape(-1)
        std = np.asarray(std, dtype=np.float64).reshape(-1)
        return cls(len(mean), int(count), mean, std**2 * int(count), np.asarray(min, np.float64).reshape(-1),
                   np.asarray(max, np.float64).reshape(-1))


class Reservoir:
    """Uniform sample of at most `size` rows from a stream (Vitter's algorithm R, vectorized per batch)."""

    def __init__(self, dim: int, size: int = 100_000, seed: int = 0):
        self.dim, self.size, self.seen = dim, size, 0
        self.rows = np.empty((0, dim))
        self.rng = np.random.default_rng(seed)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1, self.dim)
        room = self.size - len(self.rows)
        if room > 0:
            self.rows = np.concatenate([self.rows, x[:room]])
            self.seen += min(room, len(x))
            x = x[room:]
        for row in x:  # only runs once the reservoir is full
            self.seen += 1
            j = self.rng.integers(self.seen)
            if j < self.size:
                self.rows[j] = row

    def quantiles(self) -> dict[str, np.ndarray]:
        if len(self.rows) == 0:
            return {name: np.zeros(self.dim) for name in QUANTILE_NAMES}
        qs = np.quantile(self.rows, QUANTILES, axis=0)  # (Q, D)
        return dict(zip(QUANTILE_NAMES, qs, strict=True))


def stats_dict(x: np.ndarray) -> dict[str, list]:
    """min/max/mean/std/count/q.. of an array (N, D), as lists (LeRobot's stats.json layout)."""
    raw = np.asarray(x)
    raw = raw.reshape(len(raw), -1)
    x = raw.astype(np.float64)
    out = {
        "min": raw.min(0).tolist(),  # integer features keep integer min/max, as LeRobot's
        "max": raw.max(0).tolist(),
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "count": [int(len(x))],
    }
    for name, q in zip(QUANTILE_NAMES, np.quantile(x, QUANTILES, axis=0), strict=True):
        out[name] = q.tolist()
    return out


def image_stats_dict(frames: np.ndarray, max_frames: int = 32) -> dict[str, list]:
    """Per-channel stats of video frames (T, H, W, C) or depth (T, H, W), shape (C, 1, 1) as LeRobot's:
    RGB on [0, 1], depth in its stored unit (mm). Uses up to `max_frames` evenly spaced frames."""
    frames = np.asarray(frames)
    depth = frames.ndim == 3
    picks = np.unique(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).round().astype(int))
    sel = frames[picks]
    px = sel.reshape(-1, 1).astype(np.float64) if depth else sel.reshape(-1, 3) / 255.0  # (pixels, C)
    st = stats_dict(px)
    c = px.shape[1]
    out = {k: np.asarray(v).reshape(c, 1, 1).tolist() for k, v in st.items() if k != "count"}
    out["count"] = [int(len(picks))]
    return out


IMAGE_STAT_NAMES = ("min", "max", "mean", "std", *QUANTILE_NAMES, "count")


def episode_stats_columns(arrays: dict[str, np.ndarray], images: dict[str, np.ndarray] | None = None,
                          image_stats: dict[str, dict] | None = None) -> dict[str, list]:
    """Per-episode stats as the episode table's `stats/<key>/<stat>` columns (LeRobot's layout);
    `image_stats`: views' stats computed before (`image_stats_dict`'s form), used as they are."""
    cols = {}
    for key, frames in (images or {}).items():
        for stat, v in image_stats_dict(frames).items():
            cols[f"stats/{key}/{stat}"] = v
    for key, st in (image_stats or {}).items():
        for stat, v in st.items():
            cols[f"stats/{key}/{stat}"] = v
    for key, a in arrays.items():
        a = np.asarray(a)
        for stat, v in stats_dict(a.reshape(len(a), -1)).items():
            cols[f"stats/{key}/{stat}"] = v
    return cols


def compute_stats(root: str | Path, reservoir: int = 100_000, image_frames_per_episode: int = 4,
                  embodiment=None) -> dict:
    """Stream a dataset's frame tables (and a few decoded frames per episode for the views) into
    LeRobot-style statistics: {feature: {min, max, mean, std, count, q01, ..., q99}}.

    Image statistics are per channel on [0, 1] pixel values (shape (C, 1, 1), as LeRobot's);
    depth statistics are in millimetres. They use `image_frames_per_episode` evenly spaced frames.
    """
    from omega0.data.dataset import iter_data_files  # lazy: local: dataset imports this module's users

    meta = DatasetMeta.load(root, embodiment=embodiment)
    numeric = [k for k, ft in meta.features.items() if ft["dtype"] not in ("video", "image", "string")]
    run: dict[str, RunningStats] = {}
    res: dict[str, Reservoir] = {}
    rows = np.zeros(meta.num_episodes, np.int64)  # frames found per episode
    for path, cols in iter_data_files(meta, numeric):
        ep = cols["episode_index"]
        rows += np.bincount(ep[ep >= 0], minlength=meta.num_episodes)[: meta.num_episodes]
        for key in numeric:
            arr = cols[key].reshape(len(cols[key]), -1).astype(np.float64)
            _refuse_non_finite(path, key, arr, cols["episode_index"], cols["frame_index"])
            if key not in run:
                run[key] = RunningStats(arr.shape[1])
                res[key] = Reservoir(arr.shape[1], reservoir, seed=len(run))
            run[key].update(arr)
            res[key].update(arr)
    short = [(int(ep["episode_index"]), int(n), int(ep["length"])) for ep, n in zip(meta.episodes, rows, strict=True)
             if n != int(ep["length"])]
    if short:
        e, n, length = short[0]
        more = f" (and {len(short) - 1} more episodes)" if len(short) > 1 else ""
        raise DatasetError(f"{meta.root}: episode {e}: the data files hold {n} of its {length} frames{more}; "
                           "statistics over part of the data are refused (`omega0 data validate` lists the problems)")
    _refuse_invalid(meta, embodiment)
    out: dict[str, dict] = {}
    for key, r in run.items():
        out[key] = {"min": r.min.tolist(), "max": r.max.tolist(), "mean": r.mean.tolist(), "std": r.std.tolist(),
                    "count": [int(r.count)]}
        out[key].update({k: v.tolist() for k, v in res[key].quantiles().items()})
    if image_frames_per_episode > 0 and meta.views:
        out.update(_view_stats(meta, image_frames_per_episode))
    return out


def _refuse_invalid(meta, embodiment) -> None:
    """Statistics are computed only over what `validate_dataset` accepts (declared dtypes, value
    bounds, timestamps, video sizes and depth formats): what validate refuses, stats refuses.
    meta/stats.json itself is not checked: it is what is about to be replaced."""
    rep = validate_dataset(meta.root, embodiment=embodiment)
    errors = [p for p in rep.errors if p.file != STATS_PATH]
    if errors:
        first = str(errors[0]).removeprefix("ERROR: ")
        more = f" (and {len(errors) - 1} more problems)" if len(errors) > 1 else ""
        raise DatasetError(f"{meta.root}: {first}{more}; statistics refused (`omega0 data validate` lists "
                           "every problem)")


def _refuse_non_finite(path: Path, key: str, arr: np.ndarray, episode: np.ndarray, frame: np.ndarray) -> None:
    """A NaN or inf would make every statistic of `key` NaN/inf: refuse, naming where the first is."""
    bad = ~np.isfinite(arr)  # (N, D)
    if not bad.any():
        return
    row, dim = (int(i) for i in np.argwhere(bad)[0])
    e = int(episode[row])
    frames = np.flatnonzero(bad.any(1) & (episode == e))
    kind = "NaN" if np.isnan(arr[row, dim]) else "inf"
    raise DatasetError(f"{path}: episode {e}, frame {int(frame[row])}, field {key}[{dim}]: {kind} value "
                       f"({len(frames)} bad frames in this episode, {int(bad.any(1).sum())} in the file); statistics "
                       "would be NaN/inf, refused (`omega0 data validate` lists every bad value)")


def _c11(v, c: int) -> list:
    """A per-channel statistic as (C, 1, 1) nested lists, as LeRobot stores image statistics."""
    return np.asarray(v).reshape(c, 1, 1).tolist()


def _view_stats(meta, per_episode: int) -> dict:
    out = {}
    for key in meta.video_keys:
        depth = meta.is_depth(key)
        run = RunningStats(1 if depth else 3)
        sample = Reservoir(1 if depth else 3, 100_000)
        readers: dict[Path, VideoReader] = {}
        for ep in meta.episodes:
            path, from_ts = meta.episode_video(ep["episode_index"], key)
            if path not in readers:
                readers[path] = VideoReader(path, meta.fps, depth=depth, cache_frames=8)
            n = int(ep["length"])
            picks = np.unique(np.linspace(0, n - 1, min(per_episode, n)).round().astype(int))
            first = int(round(from_ts * meta.fps))
            frames = readers[path].get(first + picks)
            px = frames.reshape(-1, 1) if depth else frames.reshape(-1, 3) / 255.0  # (pixels, C)
            run.update(px)
            sample.update(px[:: max(1, len(px) // 2000)])
        for r in readers.values():
            r.close()
        c = run.dim
        out[key] = {"min": _c11(run.min, c), "max": _c11(run.max, c), "mean": _c11(run.mean, c),
                    "std": _c11(run.std, c), "count": [int(run.count)]}
        out[key].update({k: _c11(v, c) for k, v in sample.quantiles().items()})
    return out


def write_stats(root: str | Path, embodiment=None, **kwargs) -> Path:
    """Compute statistics and write meta/stats.json atomically; returns its path."""
    stats = compute_stats(root, embodiment=embodiment, **kwargs)
    path = Path(root) / STATS_PATH
    atomic_write_json(path, stats)
    log.info("wrote %s", path)
    return path
