"""`OmegaDataset`: the torch Dataset over an ω-HOME (LeRobot v3.0) dataset, and its DataLoader.

For a global frame index i (episode e, frame t) an item holds

    view keys              current images (H, W, 3) uint8; depth (H, W) uint16 mm
    observation.state      (S,) float32                 normalized when norm_stats is given
    action                 (H, 66) float32  a[t : t+H]  normalized when norm_stats is given
    action_is_pad          (H,) bool        True past the episode's end (last action repeated)
    future.<view>          (K, H, W, 3)     o[t+1 : t+K+1], clamped at the end
    future_is_pad          (K,) bool        True where clamped
    task, episode_index, frame_index, index

    time  t-1   t    t+1 ... t+K          t+H-1
    obs         [o]  [future frames ....]
    act         [a_t  a_t+1  ...................  a_t+H-1]   (past the end: repeat, mark pad)

Frame tables are read once into memory (numbers only); videos are decoded on demand with a
per-worker `VideoReader` cache (see video.py), so sequential access decodes each frame once.
"""

from __future__ import annotations

import io
import logging
import os
from collections import OrderedDict
from collections.abc import Iterator
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import torch
from torch.utils.data import DataLoader, Dataset

from omega0.data.format import DatasetError, DatasetMeta, column_to_numpy, read_parquet
from omega0.data.keys import ACTION, ACTION_IS_PAD, FUTURE_IS_PAD, FUTURE_PREFIX, IMAGE_EGO, SMPL, STATE
from omega0.data.video import VideoReader

log = logging.getLogger(__name__)

_INDEX_KEYS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def _decode_image(blob: bytes, depth: bool) -> np.ndarray:
    from PIL import Image  # lazy: Pillow only where images are drawn

    with Image.open(io.BytesIO(blob)) as im:
        if depth:
            return np.asarray(im, dtype=np.uint16)  # 16-bit grey PNG
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def load_image_column(meta: DatasetMeta, key: str) -> np.ndarray:
    """Encoded image bytes of an "image" feature for every committed frame, by global index
    (object array). HF datasets stores an image as struct<bytes: binary, path: string>."""
    blobs, index = [], []
    for ci, fi in _data_files(meta):
        path = meta.data_file(ci, fi)
        table = read_parquet(path)
        if key not in table.column_names:
            raise DatasetError(f"{path}: image column {key!r} missing")
        ep = column_to_numpy(table, "episode_index", {"dtype": "int64", "shape": [1]}, path)
        keep = ep < meta.num_episodes
        col = table.column(key).combine_chunks()
        if pa.types.is_struct(col.type):
            col = col.field("bytes")
        vals = col.to_pylist()
        blobs.extend(v for v, k in zip(vals, keep, strict=True) if k)
        index.append(column_to_numpy(table, "index", {"dtype": "int64", "shape": [1]}, path)[keep])
    order = np.argsort(np.concatenate(index), kind="stable") if index else np.zeros(0, np.int64)
    out = np.empty(len(blobs), dtype=object)
    out[:] = blobs
    return out[order]


def _data_files(meta: DatasetMeta) -> list[tuple[int, int]]:
    seen: list[tuple[int, int]] = []
    for ep in meta.episodes:
        key = (int(ep["data/chunk_index"]), int(ep["data/file_index"]))
        if key not in seen:
            seen.append(key)
    return seen


def iter_data_files(meta: DatasetMeta, keys: list[str]) -> Iterator[tuple[Path, dict[str, np.ndarray]]]:
    """Yield (path, {key: array}) per data file, for committed episodes only; the arrays
    always include "episode_index" and "frame_index" (to name where a problem is)."""
    total = meta.num_episodes
    index_ft = {"dtype": "int64", "shape": [1]}
    for ci, fi in _data_files(meta):
        path = meta.data_file(ci, fi)
        table = read_parquet(path)
        want = list(dict.fromkeys(list(keys) + ["episode_index", "frame_index"]))
        missing = [k for k in want if k not in table.column_names]
        if missing:
            raise DatasetError(f"{path}: columns {missing} missing")
        cols = {k: column_to_numpy(table, k, meta.features.get(k, index_ft), path) for k in want}
        keep = cols["episode_index"] < total
        yield path, {k: v[keep] for k, v in cols.items()}


def iter_frame_tables(meta: DatasetMeta, keys: list[str]) -> Iterator[tuple[str, np.ndarray]]:
    """Yield (key, array) per data file, for committed episodes only."""
    for _, cols in iter_data_files(meta, keys):
        for key in keys:
            yield key, cols[key]


# Frame tables already read in this process, shared (read-only) by every OmegaDataset over the
# same dataset (e.g. one per view in training). Keyed by the files' mtimes and sizes, so a change is seen.
_TABLE_CACHE: OrderedDict[tuple, dict[str, np.ndarray]] = OrderedDict()
_TABLE_CACHE_SIZE = 4


def load_frame_table(meta: DatasetMeta, keys: list[str]) -> dict[str, np.ndarray]:
    """Numeric columns of every committed frame, sorted by global index (read-only arrays)."""
    keys = list(dict.fromkeys(list(keys) + list(_INDEX_KEYS)))
    files = [meta.root / "meta/info.json"] + [meta.data_file(ci, fi) for ci, fi in _data_files(meta)]
    stamps = tuple((st.st_mtime_ns, st.st_size) for st in (p.stat() for p in files if p.exists()))
    cache_key = (str(meta.root.resolve()), stamps, meta.num_frames, tuple(keys))
    if cache_key in _TABLE_CACHE:
        _TABLE_CACHE.move_to_end(cache_key)
        return _TABLE_CACHE[cache_key]
    out = _read_frame_table(meta, keys)
    for v in out.values():
        v.flags.writeable = False
    _TABLE_CACHE[cache_key] = out
    while len(_TABLE_CACHE) > _TABLE_CACHE_SIZE:
        _TABLE_CACHE.popitem(last=False)
    return out


def _read_frame_table(meta: DatasetMeta, keys: list[str]) -> dict[str, np.ndarray]:
    parts: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    for key, arr in iter_frame_tables(meta, keys):
        parts[key].append(arr)
    out = {k: (np.concatenate(v) if v else np.zeros((0,))) for k, v in parts.items()}
    order = np.argsort(out["index"], kind="stable")
    out = {k: v[order] for k, v in out.items()}
    n = meta.num_frames
    if len(out["index"]) != n:
        raise DatasetError(f"{meta.root}: the episode table lists {n} frames but the data files hold "
                           f"{len(out['index'])}")
    for ep in meta.episodes:
        a, b = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        e = int(ep["episode_index"])
        if b - a != int(ep["length"]) or not np.all(out["episode_index"][a:b] == e):
            raise DatasetError(f"{meta.root}: rows {a}:{b} of the frame table are not episode {e}")
    return out


class OmegaDataset(Dataset):
    """See the module docstring. `views=None` means every view the dataset has."""

    def __init__(
        self,
        root: str | Path,
        horizon: int = 25,
        future_frames: int = 8,
        views: tuple[str, ...] | None = (IMAGE_EGO,),
        norm_stats=None,
        load_future: bool = True,
        embodiment=None,
        cache_frames: int = 256,
        max_open_videos: int = 8,
    ):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if future_frames < 0:
            raise ValueError(f"future_frames must be >= 0, got {future_frames}")
        self.root = Path(root)
        self.meta = DatasetMeta.load(self.root, embodiment=embodiment)
        self.horizon, self.future_frames, self.load_future = int(horizon), int(future_frames), bool(load_future)
        available = self.meta.views
        self.views = tuple(available if views is None else views)
        missing = [v for v in self.views if v not in available]
        if missing:
            raise DatasetError(f"{self.root}: views {missing} requested, but the dataset has only {list(available)}")
        if norm_stats is not None:
            norm_stats.check_embodiment(self.meta.embodiment)
        self.norm_stats = norm_stats
        keys = [STATE, ACTION] + ([SMPL] if self.meta.has_smpl else [])
        self._table = load_frame_table(self.meta, keys)
        self._ep_from = np.array([int(e["dataset_from_index"]) for e in self.meta.episodes], dtype=np.int64)
        self._ep_to = np.array([int(e["dataset_to_index"]) for e in self.meta.episodes], dtype=np.int64)
        self._images = {k: load_image_column(self.meta, k) for k in self.views if k in self.meta.image_keys}
        self._cache_frames, self._max_open = cache_frames, max_open_videos
        self._readers: OrderedDict[Path, VideoReader] = OrderedDict()

    def __len__(self) -> int:
        return self.meta.num_frames

    @property
    def embodiment(self):
        return self.meta.embodiment

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_readers"] = OrderedDict()  # decoders never cross a process boundary
        return state

    # ------------------------------------------------------------------ video access
    def _reader(self, path: Path, depth: bool) -> VideoReader:
        r = self._readers.get(path)
        if r is None:
            r = VideoReader(path, self.meta.fps, depth=depth, cache_frames=self._cache_frames)
            self._readers[path] = r
            while len(self._readers) > self._max_open:
                _, old = self._readers.popitem(last=False)
                old.close()
        self._readers.move_to_end(path)
        return r

    def _frames(self, key: str, episode: int, rows: np.ndarray) -> np.ndarray:
        """Decoded frames of view `key` at frame-table rows `rows` of one episode."""
        if key in self.meta.image_keys:
            blobs = self._images.get(key)
            if blobs is None:  # read_episode of a view not requested at construction
                blobs = self._images[key] = load_image_column(self.meta, key)
            try:
                return np.stack([_decode_image(blobs[r], self.meta.is_depth(key)) for r in rows])
            except (OSError, ValueError, TypeError) as exc:
                raise DatasetError(f"episode {episode}, view {key}: undecodable image ({exc})") from exc
        path, from_ts = self.meta.episode_video(episode, key)
        ts = self._table["timestamp"][rows].astype(np.float64)
        numbers = np.round((from_ts + ts) * self.meta.fps).astype(np.int64)
        reader = self._reader(path, self.meta.is_depth(key))
        try:
            return reader.get(numbers)
        except (IndexError, FileNotFoundError) as exc:
            raise DatasetError(f"episode {episode}, view {key}: {exc}") from exc
        except av.error.FFmpegError as exc:  # a corrupt file: name where, not just FFmpeg's words
            reader.close()  # the decoder may be left in a bad state; reopen on the next read
            lo, hi = int(numbers.min()), int(numbers.max())
            first = int(round(from_ts * self.meta.fps))  # the episode's first frame in the file
            where = f"frame {lo - first}" if lo == hi else f"frames {lo - first}-{hi - first}"
            raise DatasetError(f"{path}: episode {episode}, {where}, view {key}: the video does not decode ({exc}); "
                               f"`omega0 data validate --decode {self.meta.root}` lists every bad file") from exc

    def _episode_of(self, i: int) -> int:
        return int(np.searchsorted(self._ep_to, i, side="right"))

    # ------------------------------------------------------------------ items
    def __getitem__(self, i: int) -> dict:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame index {i} out of range for {n} frames")
        i = int(i) % n
        e = self._episode_of(i)
        end = int(self._ep_to[e])  # exclusive
        t = self._table
        steps = i + np.arange(self.horizon)
        act_rows = np.minimum(steps, end - 1)
        state = t[STATE][i]
        action = t[ACTION][act_rows]  # (H, 66)
        if self.norm_stats is not None:
            state = self.norm_stats.normalize_state(state)
            action = self.norm_stats.normalize_action(action)
        item = {
            STATE: torch.from_numpy(np.array(state, dtype=np.float32)),  # a copy: the table is read-only
            ACTION: torch.from_numpy(np.ascontiguousarray(action, dtype=np.float32)),
            ACTION_IS_PAD: torch.from_numpy(steps >= end),
            "task": self.meta.tasks[int(t["task_index"][i])] if self.meta.tasks else self.meta.episodes[e]["task"],
            "episode_index": int(t["episode_index"][i]),
            "frame_index": int(t["frame_index"][i]),
            "index": int(t["index"][i]),
        }
        want_future = self.load_future and self.future_frames > 0
        fut_steps = i + 1 + np.arange(self.future_frames)
        fut_rows = np.minimum(fut_steps, end - 1)
        for key in self.views:
            rows = np.concatenate([[i], fut_rows]) if want_future else np.array([i])
            frames = self._frames(key, e, rows)
            item[key] = torch.from_numpy(np.ascontiguousarray(frames[0]))
            if want_future:
                item[FUTURE_PREFIX + key] = torch.from_numpy(np.ascontiguousarray(frames[1:]))
        if want_future:
            item[FUTURE_IS_PAD] = torch.from_numpy(fut_steps >= end)
        return item

    def read_episode(self, episode: int, keys: list[str] | None = None) -> dict:
        """Whole-episode numpy arrays: views decoded, numbers as stored (not normalized)."""
        if not 0 <= episode < self.meta.num_episodes:
            raise IndexError(f"episode {episode} out of range ({self.meta.num_episodes} episodes)")
        ep = self.meta.episodes[episode]
        a, b = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        numeric = [k for k in self._table if k not in ("index",)] + ["index"]
        all_keys = list(self.meta.views) + numeric + ["task", "stages"]
        keys = all_keys if keys is None else list(keys)
        out: dict = {}
        rows = np.arange(a, b)
        for key in keys:
            if key in self.meta.views:
                out[key] = self._frames(key, episode, rows)
            elif key in self._table:
                out[key] = self._table[key][a:b].copy()
            elif key == "task":
                out[key] = ep["task"]
            elif key == "stages":
                out[key] = ep.get("stages")
            else:
                raise KeyError(f"episode {episode}: no key {key!r}; available: {all_keys}")
        return out


def _worker_init(_worker_id: int) -> None:
    torch.set_num_threads(1)  # each worker decodes; one thread each keeps two cores busy, not thrashed


def make_dataloader(
    ds: Dataset,
    batch_size: int,
    shuffle: bool = True,
    num_workers: int | None = None,
    seed: int = 0,
    drop_last: bool = False,
    prefetch_factor: int = 4,
    **kwargs,
) -> DataLoader:
    """A DataLoader that keeps the machine's cores busy decoding: by default 2 workers (or the
    CPU count if lower), persistent, each prefetching `prefetch_factor` batches."""
    if num_workers is None:
        num_workers = min(2, os.cpu_count() or 1)
    gen = torch.Generator()
    gen.manual_seed(seed)
    opts = dict(batch_size=batch_size, shuffle=shuffle, num_workers=num_workers, drop_last=drop_last, generator=gen)
    if num_workers > 0:
        opts.update(persistent_workers=True, prefetch_factor=prefetch_factor, worker_init_fn=_worker_init)
    opts.update(kwargs)
    return DataLoader(ds, **opts)
