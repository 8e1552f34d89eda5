"""`DatasetWriter`: append ω-HOME episodes to a LeRobot v3.0 dataset, crash-safely.

    with DatasetWriter.create(root, embodiment="g1_dex3") as w:
        w.add_episode({IMAGE_EGO: rgb (T,H,W,3) uint8, IMAGE_EXO: ..., DEPTH_EXO: (T,H,W) uint16 mm,
                       STATE: (T,S) float32, ACTION: (T,66) float32, SMPL: (T,75) float32,
                       "task": "...", "stages": {"names": [...], "completed": [0/1, ...]}})
    DatasetWriter.open(root)  # append more; discards an episode a crash left unfinished

Commit protocol for one episode (every file write is temp-name + os.replace):
 1. validate the arrays
 2. write meta/.pending_episode.json (the episode index and the size of every file before),
    then encode each view to a staging MP4 (meta/.staging/)
 3. data parquet <- old rows + new rows; each video <- old packets + new packets (remux)
 4. episode table, tasks.parquet, then info.json: the commit point
 5. remove the pending marker
A crash anywhere before 4's info.json leaves the dataset readable (readers trust info.json's
totals and ignore rows past them); `open` then cuts every file back to its recorded size.
Rewriting the current shared file per episode costs O(file size); files roll over at
data_files_size_in_mb / video_files_size_in_mb, which bounds it.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from omega0.data.format import (
    CODEBASE_VERSION,
    DATA_PATH,
    DEFAULT_CHUNK_SIZE,
    DEFAULT_DATA_FILE_SIZE_IN_MB,
    DEFAULT_MAX_FRAMES_PER_FILE,
    DEFAULT_VIDEO_FILE_SIZE_IN_MB,
    EPISODES_PATH,
    INFO_PATH,
    OMEGA0_FORMAT_VERSION,
    PENDING_PATH,
    STAGING_DIR,
    TASKS_PATH,
    VIDEO_PATH,
    DatasetError,
    arrow_type,
    atomic_write_parquet,
    build_features,
    hf_features_metadata,
    next_chunk_file,
    read_parquet,
    read_tasks,
    tasks_table,
)
from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, SMPL, STATE, TASK
from omega0.data.stats import episode_stats_columns
from omega0.data.stats import write_stats as write_dataset_stats
from omega0.data.video import (
    DEPTH_CODEC,
    DEPTH_PIX_FMT,
    VideoConfig,
    append_video,
    codec_family,
    count_frames,
    encode_video,
    resolve_codec,
    truncate_video,
)
from omega0.data.writer_checks import check_episode, check_layout
from omega0.embodiment import get_embodiment
from omega0.fileio import atomic_write_json

log = logging.getLogger(__name__)

_NUMERIC = (STATE, ACTION, SMPL)
EPISODES_PER_FILE = 1000  # rows of one episode-table file (it is rewritten per episode)


def video_config_from_info(info: dict) -> VideoConfig:
    """The RGB encoding a dataset was written with (info.json's "video_encoding"), to append alike."""
    keys = ("codec", "crf", "gop", "pix_fmt", "fallback_codec")
    return VideoConfig(**{k: v for k, v in info.get("video_encoding", {}).items() if k in keys})


@dataclass(frozen=True)
class _Slot:
    """Where one episode goes: its index and first frame, and (chunk, file, rows/frames before) per file."""

    index: int
    from_index: int
    length: int
    data: tuple[int, int, int]
    episodes: tuple[int, int, int]
    videos: dict[str, tuple[int, int, int]]

    def data_path(self, root: Path) -> Path:
        return root / DATA_PATH.format(chunk_index=self.data[0], file_index=self.data[1])

    def episodes_path(self, root: Path) -> Path:
        return root / EPISODES_PATH.format(chunk_index=self.episodes[0], file_index=self.episodes[1])

    def video_path(self, root: Path, key: str) -> Path:
        c, f, _ = self.videos[key]
        return root / VIDEO_PATH.format(video_key=key, chunk_index=c, file_index=f)


class DatasetWriter:
    """Writes episodes; see the module docstring. Use `create` or `open`, not the constructor."""

    def __init__(self, root: Path, info: dict, video_config: VideoConfig):
        self.root = Path(root)
        self.info = info
        self.video_config = video_config
        self.features = info["features"]
        self.embodiment = get_embodiment(info["embodiment"])
        self.views = tuple(info["views"])
        self.fps = int(info["fps"])
        self.tasks = read_tasks(self.root / TASKS_PATH) if (self.root / TASKS_PATH).exists() else []
        self._closed = False
        self.discarded_episode: int | None = None

    # ----------------------------------------------------------------------------- construction
    @classmethod
    def create(
        cls,
        root: str | Path,
        embodiment: str = "g1_dex3",
        fps: int = 30,
        views: tuple[str, ...] = (IMAGE_EGO, IMAGE_EXO, DEPTH_EXO),
        image_size: tuple[int, int] = (96, 96),
        has_smpl: bool = True,
        robot_type: str | None = None,
        video_config: VideoConfig | None = None,
        chunks_size: int = DEFAULT_CHUNK_SIZE,
        data_files_size_in_mb: float = DEFAULT_DATA_FILE_SIZE_IN_MB,
        video_files_size_in_mb: float = DEFAULT_VIDEO_FILE_SIZE_IN_MB,
        max_frames_per_file: int = DEFAULT_MAX_FRAMES_PER_FILE,
    ) -> DatasetWriter:
        """Start a new, empty dataset at `root` (which must not hold one already).

        A data or video file is closed for appending once it passes its size limit or
        `max_frames_per_file` frames (appending re-muxes the current file, so this bounds the
        cost of one append; LeRobot readers handle any number of files)."""
        root = Path(root)
        if (root / INFO_PATH).exists():
            raise FileExistsError(f"{root}: a dataset exists here already; use DatasetWriter.open to append")
        emb = get_embodiment(embodiment)
        views = tuple(views)
        h, w = check_layout(views, image_size, fps)
        video_config = video_config or VideoConfig()
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type or "unitree_g1",
            "total_episodes": 0,
            "total_frames": 0,
            "total_tasks": 0,
            "chunks_size": int(chunks_size),
            "data_files_size_in_mb": data_files_size_in_mb,
            "video_files_size_in_mb": video_files_size_in_mb,
            "fps": int(fps),
            "splits": {},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if views else None,
            "features": build_features(emb, views, (h, w), has_smpl, _video_info(views, h, w, fps, video_config)),
            # omega0's additions (LeRobot ignores unknown keys)
            "embodiment": emb.name,
            "views": list(views),
            "omega0_format_version": OMEGA0_FORMAT_VERSION,
            "omega0_max_frames_per_file": int(max_frames_per_file),
            "depth_encoding": "FFV1 gray16le in MP4, lossless, uint16 millimetres (0 = no reading)",
            "video_encoding": {"codec": video_config.codec, "crf": video_config.crf, "gop": video_config.gop,
                               "pix_fmt": video_config.pix_fmt, "fallback_codec": video_config.fallback_codec},
            "cursor": {"data": [0, 0, 0], "videos": {v: [0, 0, 0] for v in views}, "episodes": [0, 0, 0]},
        }
        root.mkdir(parents=True, exist_ok=True)
        atomic_write_parquet(root / TASKS_PATH, tasks_table([]))
        atomic_write_json(root / INFO_PATH, info)
        return cls(root, info, video_config)

    @classmethod
    def open(cls, root: str | Path, video_config: VideoConfig | None = None) -> DatasetWriter:
        """Open an omega0-written dataset to append episodes; an unfinished episode left by a crash
        is reported (logged, and in `.discarded_episode`) and removed."""
        root = Path(root)
        info_path = root / INFO_PATH
        if not info_path.exists():
            raise FileNotFoundError(f"{info_path}: no dataset to open (use DatasetWriter.create)")
        info = json.loads(info_path.read_text())
        if "cursor" not in info or "embodiment" not in info:
            raise DatasetError(f"{info_path}: not written by omega0's DatasetWriter; appending to it is not supported")
        writer = cls(root, info, video_config or video_config_from_info(info))
        writer._recover()
        return writer

    # ----------------------------------------------------------------------------- recovery
    def _recover(self) -> None:
        pending = self.root / PENDING_PATH
        staging = self.root / STAGING_DIR
        if pending.exists():
            p = json.loads(pending.read_text())
            ep = int(p["episode_index"])
            if ep < self.info["total_episodes"]:
                log.info("%s: episode %d was committed before the writer stopped", self.root, ep)
            else:
                self.discarded_episode = ep
                log.warning("%s: discarding episode %d, left unfinished by a writer that stopped mid-episode",
                            self.root, ep)
                self._rollback(p)
            pending.unlink()
        if staging.exists():
            shutil.rmtree(staging)

    def _rollback(self, p: dict) -> None:
        d = p["data"]
        self._truncate_parquet(self.root / d["path"], int(d["rows_before"]))
        e = p["episodes"]
        self._truncate_parquet(self.root / e["path"], int(e["rows_before"]))
        for v in p["videos"].values():
            path = self.root / v["path"]
            if path.exists() and count_frames(path) != int(v["frames_before"]):
                truncate_video(path, int(v["frames_before"]), self.fps)
        tasks = self.tasks[: int(self.info["total_tasks"])]
        if len(tasks) != len(self.tasks):
            self.tasks = tasks
            atomic_write_parquet(self.root / TASKS_PATH, tasks_table(tasks))

    @staticmethod
    def _truncate_parquet(path: Path, rows: int) -> None:
        if not path.exists():
            return
        if rows == 0:
            path.unlink()
            return
        try:
            table = read_parquet(path)
        except DatasetError:
            raise DatasetError(f"{path}: damaged and cannot be cut back to its {rows} committed rows") from None
        if table.num_rows != rows:
            atomic_write_parquet(path, table.slice(0, rows))

    # ----------------------------------------------------------------------------- writing
    def _check_episode(self, ep: dict, encoded: dict, image_stats: dict) -> int:
        return check_episode(ep, encoded, image_stats, index=self.info["total_episodes"],
                             embodiment=self.embodiment, features=self.features, views=self.views)

    def add_episode(self, ep: dict, encoded: dict[str, Path] | None = None,
                    image_stats: dict[str, dict] | None = None) -> int:
        """Append one episode (see the module docstring for the keys); returns its index.

        `encoded`: views already encoded as this dataset encodes them (view key -> an MP4 of the
        episode's frames alone, e.g. cut out of another dataset by `extract_video`), appended as
        they are instead of encoding `ep`'s frames; the files are consumed. The episode's image
        statistics come from `ep`'s frames, or, for an encoded view whose frames `ep` leaves out,
        from `image_stats` (view key -> the stats the source computed, `stats.image_stats_dict`'s
        form), so that nothing is decoded."""
        if self._closed:
            raise RuntimeError("DatasetWriter is closed")
        encoded = dict(encoded or {})
        image_stats = dict(image_stats or {})
        T = self._check_episode(ep, encoded, image_stats)  # 1.
        slot = self._plan(T)
        self._mark_pending(slot)  # 2.
        staged = {**self._encode_views(ep, skip=encoded), **encoded}
        task = ep[TASK]
        task_index = self.tasks.index(task) if task in self.tasks else len(self.tasks)
        self._append_frames(ep, slot, task_index)  # 3.
        video_columns = self._append_videos(slot, staged)
        self._append_episode_row(ep, slot, task_index, video_columns, image_stats)  # 4.
        if task_index == len(self.tasks):
            self.tasks.append(task)
            atomic_write_parquet(self.root / TASKS_PATH, tasks_table(self.tasks))
        self._commit(slot)
        (self.root / PENDING_PATH).unlink()  # 5.
        shutil.rmtree(self.root / STAGING_DIR, ignore_errors=True)
        return slot.index

    def _plan(self, T: int) -> _Slot:
        """Where the next episode of T frames goes (rolling over files that are full)."""
        info = self.info
        cursor = info["cursor"]
        max_frames = int(info.get("omega0_max_frames_per_file", DEFAULT_MAX_FRAMES_PER_FILE))
        data = self._target(cursor["data"], DATA_PATH, None, info["data_files_size_in_mb"], T, max_frames)
        episodes = self._target(cursor["episodes"], EPISODES_PATH, None, info["data_files_size_in_mb"], 1,
                                EPISODES_PER_FILE)
        videos = {
            key: self._target(cursor["videos"][key], VIDEO_PATH, key, info["video_files_size_in_mb"], T, max_frames)
            for key in self.views
        }
        return _Slot(int(info["total_episodes"]), int(info["total_frames"]), T, data, episodes, videos)

    def _mark_pending(self, slot: _Slot) -> None:
        """The pending marker: the episode index and the size of every file it is about to change."""
        root = self.root
        atomic_write_json(
            root / PENDING_PATH,
            {
                "episode_index": slot.index,
                "data": {"path": str(slot.data_path(root).relative_to(root)), "rows_before": slot.data[2]},
                "episodes": {"path": str(slot.episodes_path(root).relative_to(root)), "rows_before": slot.episodes[2]},
                "videos": {k: {"path": str(slot.video_path(root, k).relative_to(root)),
                               "frames_before": slot.videos[k][2]}
                           for k in self.views},
            },
        )

    def _encode_views(self, ep: dict, skip=()) -> dict[str, Path]:
        """Encode each view (the slow part) into a staging file, outside any shared file."""
        staging = self.root / STAGING_DIR
        staging.mkdir(parents=True, exist_ok=True)
        staged = {}
        for key in self.views:
            if key in skip:
                continue
            path = staging / f"{key}.mp4"
            encode_video(path, np.asarray(ep[key]), self.fps, depth=key == DEPTH_EXO, cfg=self.video_config)
            staged[key] = path
        return staged

    def _append_frames(self, ep: dict, slot: _Slot, task_index: int) -> None:
        """The data file <- its old rows + the episode's frames."""
        data_path = slot.data_path(self.root)
        frames = self._frame_table(ep, slot.length, slot.index, slot.from_index, task_index)
        if slot.data[2]:
            old = read_parquet(data_path).slice(0, slot.data[2])
            frames = pa.concat_tables([old, frames.cast(old.schema)])
        atomic_write_parquet(data_path, frames)

    def _append_videos(self, slot: _Slot, staged: dict[str, Path]) -> dict:
        """Each video file <- its old packets + the staged episode's; -> the episode row's video columns."""
        columns: dict = {}
        for key in self.views:
            c, f, n_before = slot.videos[key]
            from_ts = append_video(slot.video_path(self.root, key), staged[key], n_before, self.fps)
            columns[f"videos/{key}/chunk_index"] = c
            columns[f"videos/{key}/file_index"] = f
            columns[f"videos/{key}/from_timestamp"] = from_ts
            columns[f"videos/{key}/to_timestamp"] = from_ts + slot.length / self.fps
        return columns

    def _append_episode_row(self, ep: dict, slot: _Slot, task_index: int, video_columns: dict,
                            image_stats: dict) -> None:
        """The episode table <- its old rows + this episode's (locations, stage marks, per-episode stats)."""
        T, idx, from_index = slot.length, slot.index, slot.from_index
        stages = ep.get("stages")
        row = {
            "episode_index": idx,
            "tasks": [ep[TASK]],
            "length": T,
            "data/chunk_index": slot.data[0],
            "data/file_index": slot.data[1],
            "dataset_from_index": from_index,
            "dataset_to_index": from_index + T,
            **video_columns,
            "meta/episodes/chunk_index": slot.episodes[0],
            "meta/episodes/file_index": slot.episodes[1],
            "stages/names": list(stages["names"]) if stages else None,
            "stages/completed": ([int(x) for x in stages.get("completed", [0] * len(stages["names"]))]
                                 if stages else None),
            **episode_stats_columns(
                {
                    **{k: np.asarray(ep[k], dtype=np.float32) for k in _NUMERIC if k in self.features},
                    "timestamp": (np.arange(T) / self.fps).astype(np.float32),
                    "frame_index": np.arange(T),
                    "episode_index": np.full(T, idx),
                    "index": np.arange(from_index, from_index + T),
                    "task_index": np.full(T, task_index),
                },
                images={k: np.asarray(ep[k]) for k in self.views if k in ep},
                image_stats={k: image_stats[k] for k in self.views if k not in ep},
            ),
        }
        eps_path = slot.episodes_path(self.root)
        table = self._episode_table(row)
        if slot.episodes[2]:
            old = read_parquet(eps_path).slice(0, slot.episodes[2])
            table = pa.concat_tables([old, table.cast(old.schema)])
        atomic_write_parquet(eps_path, table)

    def _commit(self, slot: _Slot) -> None:
        """Advance the cursors and totals and replace info.json: the commit point."""
        info, cursor, T = self.info, self.info["cursor"], slot.length
        cursor["data"] = [slot.data[0], slot.data[1], slot.data[2] + T]
        cursor["episodes"] = [slot.episodes[0], slot.episodes[1], slot.episodes[2] + 1]
        for key in self.views:
            c, f, n_before = slot.videos[key]
            cursor["videos"][key] = [c, f, n_before + T]
        info["total_episodes"] = slot.index + 1
        info["total_frames"] = slot.from_index + T
        info["total_tasks"] = len(self.tasks)
        info["splits"] = {"train": f"0:{slot.index + 1}"}
        atomic_write_json(self.root / INFO_PATH, info)

    def _target(self, cur: list[int], template: str, key: str | None, limit_mb: float, adding: int,
                max_units: int) -> tuple[int, int, int]:
        """(chunk, file, units already in it) for the next write, rolling over a full file."""
        c, f, n = cur
        path = self.root / template.format(chunk_index=c, file_index=f, video_key=key)
        full = n + adding > max_units or (path.exists() and path.stat().st_size / 2**20 >= limit_mb)
        if n > 0 and full:
            c, f = next_chunk_file(c, f, int(self.info["chunks_size"]))
            n = 0
        return c, f, n

    def _frame_table(self, ep: dict, T: int, idx: int, from_index: int, task_index: int) -> pa.Table:
        cols, fields = {}, []
        for key, ft in self.features.items():
            if ft["dtype"] == "video":
                continue
            typ = arrow_type(ft)
            if key in _NUMERIC:
                a = np.ascontiguousarray(np.asarray(ep[key], dtype=np.float32))  # (T, D)
                arr = pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), ft["shape"][0])
            elif key == "timestamp":
                arr = pa.array((np.arange(T) / self.fps).astype(np.float32))
            elif key == "frame_index":
                arr = pa.array(np.arange(T, dtype=np.int64))
            elif key == "episode_index":
                arr = pa.array(np.full(T, idx, dtype=np.int64))
            elif key == "index":
                arr = pa.array(np.arange(from_index, from_index + T, dtype=np.int64))
            elif key == "task_index":
                arr = pa.array(np.full(T, task_index, dtype=np.int64))
            else:
                raise DatasetError(f"feature {key!r} has no writer")
            cols[key] = arr
            fields.append(pa.field(key, typ))
        schema = pa.schema(fields, metadata={b"huggingface": hf_features_metadata(self.features)})
        return pa.table(cols, schema=schema)

    @staticmethod
    def _episode_table(row: dict) -> pa.Table:
        fields = []
        for k, v in row.items():
            if k in ("tasks", "stages/names"):
                typ = pa.list_(pa.string())
            elif k == "stages/completed":
                typ = pa.list_(pa.int64())
            elif k.endswith("/from_timestamp") or k.endswith("/to_timestamp"):
                typ = pa.float64()
            elif k.startswith("stats/"):
                nested = bool(v) and isinstance(v[0], list)  # image stats: (C, 1, 1)
                leaf = v[0][0][0] if nested else v[0]
                integer = isinstance(leaf, (int, np.integer)) and not isinstance(leaf, bool)
                elem = pa.int64() if integer else pa.float64()
                typ = pa.list_(pa.list_(pa.list_(elem))) if nested else pa.list_(elem)
            else:
                typ = pa.int64()
            fields.append(pa.field(k, typ))
        return pa.Table.from_pylist([row], schema=pa.schema(fields))

    # ----------------------------------------------------------------------------- lifecycle
    @property
    def num_episodes(self) -> int:
        return int(self.info["total_episodes"])

    def close(self, write_stats: bool = True) -> None:
        """Finish writing. Episodes are committed as they are added; this (re)computes
        meta/stats.json over the whole dataset unless `write_stats` is False."""
        if self._closed:
            return
        self._closed = True
        if write_stats and self.info["total_episodes"]:
            write_dataset_stats(self.root)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._closed = True  # leave the dataset as committed; the next open cleans up


def _video_info(views: tuple[str, ...], h: int, w: int, fps: int, video_config: VideoConfig) -> dict:
    """Each view's `info` entry in the features: RGB in the configured codec, depth lossless."""
    rgb_codec = codec_family(resolve_codec(video_config))
    video_info = {}
    for v in views:
        depth = v == DEPTH_EXO
        video_info[v] = {
            "video.height": h,
            "video.width": w,
            "video.codec": DEPTH_CODEC if depth else rgb_codec,
            "video.pix_fmt": DEPTH_PIX_FMT if depth else video_config.pix_fmt,
            "video.is_depth_map": depth,
            "video.fps": fps,
            "video.channels": 1 if depth else 3,
            "has_audio": False,
            **({"video.depth_unit": "mm"} if depth else {}),
            **({"video.lossless": True} if depth or rgb_codec == "ffv1" else {}),
        }
    return video_info
