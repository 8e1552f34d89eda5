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
from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, SMPL, SMPL_DIM, STATE, TASK, VIEW_KEYS
from omega0.data.stats import episode_stats_columns
from omega0.data.video import VideoConfig, append_video, count_frames, encode_video, truncate_video
from omega0.embodiment import HAND_COMMAND_DIM, LATENT_DIM, get_embodiment
from omega0.fileio import atomic_write_json

log = logging.getLogger(__name__)

_NUMERIC = (STATE, ACTION, SMPL)
EPISODES_PER_FILE = 1000  # rows of one episode-table file (it is rewritten per episode)


def video_config_from_info(info: dict) -> VideoConfig:
    """The RGB encoding a dataset was written with (info.json's "video_encoding"), to append alike."""
    keys = ("codec", "crf", "gop", "pix_fmt", "fallback_codec")
    return VideoConfig(**{k: v for k, v in info.get("video_encoding", {}).items() if k in keys})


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
    ) -> "DatasetWriter":
        """Start a new, empty dataset at `root` (which must not hold one already).

        A data or video file is closed for appending once it passes its size limit or
        `max_frames_per_file` frames (appending re-muxes the current file, so this bounds the
        cost of one append; LeRobot readers handle any number of files)."""
        root = Path(root)
        if (root / INFO_PATH).exists():
            raise FileExistsError(f"{root}: a dataset exists here already; use DatasetWriter.open to append")
        emb = get_embodiment(embodiment)
        views = tuple(views)
        for v in views:
            if v not in VIEW_KEYS:
                raise ValueError(f"unknown view {v!r}; known: {VIEW_KEYS}")
        if len(set(views)) != len(views):
            raise ValueError(f"views repeat: {views}")
        h, w = (int(x) for x in image_size)
        if h <= 0 or w <= 0 or h % 2 or w % 2:
            raise ValueError(f"image_size must be positive and even (yuv420p video), got {image_size}")
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        video_config = video_config or VideoConfig()
        from omega0.data.video import DEPTH_CODEC, DEPTH_PIX_FMT, codec_family, resolve_codec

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
            "features": build_features(emb, views, (h, w), has_smpl, video_info),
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
    def open(cls, root: str | Path, video_config: VideoConfig | None = None) -> "DatasetWriter":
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
                log.warning("%s: discarding episode %d, left unfinished by a writer that stopped mid-episode", self.root, ep)
                self._rollback(p)
            pending.unlink()
        if staging.exists():
            shutil.rmtree(staging)

    def _rollback(self, p: dict) -> None:
        d = p["data"]
        self._truncate_parquet(self.root / d["path"], int(d["rows_before"]))
        e = p["episodes"]
        self._truncate_parquet(self.root / e["path"], int(e["rows_before"]))
        for key, v in p["videos"].items():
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
    def _check_episode(self, ep: dict) -> int:
        if not isinstance(ep, dict):
            raise TypeError(f"an episode is a dict of arrays, got {type(ep).__name__}")
        idx = self.info["total_episodes"]
        where = f"episode {idx}"
        for key in (STATE, ACTION) + self.views:
            if key not in ep:
                raise ValueError(f"{where}: missing {key!r}")
        task = ep.get(TASK)
        if not isinstance(task, str) or not task.strip():
            raise ValueError(f"{where}: 'task' must be a non-empty string, got {task!r}")
        T = len(ep[STATE])
        if T == 0:
            raise ValueError(f"{where}: no frames")
        specs = {STATE: (self.embodiment.state_dim,), ACTION: (self.embodiment.action_dim,)}
        if SMPL in self.features:
            if SMPL not in ep:
                raise ValueError(f"{where}: this dataset has {SMPL!r}; the episode lacks it")
            specs[SMPL] = (SMPL_DIM,)
        elif SMPL in ep:
            raise ValueError(f"{where}: {SMPL!r} given but the dataset was created with has_smpl=False")
        for key, shape in specs.items():
            a = np.asarray(ep[key])
            if a.shape != (T,) + shape:
                raise ValueError(f"{where}: {key!r} must have shape ({T}, {shape[0]}), got {a.shape}")
            if not np.issubdtype(a.dtype, np.floating):
                raise ValueError(f"{where}: {key!r} must be float, got {a.dtype}")
            bad = ~np.isfinite(a)
            if bad.any():
                t, d = np.argwhere(bad)[0]
                raise ValueError(f"{where}: {key!r} has {int(bad.sum())} NaN/inf values (first at frame {t}, dim {d})")
        hand = np.asarray(ep[ACTION])[:, LATENT_DIM : LATENT_DIM + HAND_COMMAND_DIM]
        if (hand < 0).any() or (hand > 1).any():
            t, d = np.argwhere((hand < 0) | (hand > 1))[0]
            raise ValueError(f"{where}: hand command {['left', 'right'][d]} = {hand[t, d]:g} at frame {t} is outside [0, 1]")
        h, w = self.features[self.views[0]]["shape"][:2] if self.views else (0, 0)
        for key in self.views:
            a = np.asarray(ep[key])
            want = (T, h, w) if key == DEPTH_EXO else (T, h, w, 3)
            dtype = np.uint16 if key == DEPTH_EXO else np.uint8
            if a.shape != want or a.dtype != dtype:
                raise ValueError(f"{where}: {key!r} must be {np.dtype(dtype).name} {want}, got {a.dtype} {a.shape}")
        stages = ep.get("stages")
        if stages is not None:
            if not isinstance(stages, dict) or set(stages) - {"names", "completed"} or "names" not in stages:
                raise ValueError(f"{where}: 'stages' must be {{'names': [...], 'completed': [0/1, ...]}}, got {stages!r}")
            names, done = list(stages["names"]), list(stages.get("completed", [0] * len(stages["names"])))
            if len(names) != len(done) or any(int(x) not in (0, 1) for x in done):
                raise ValueError(f"{where}: stage marks must be one 0/1 per stage name, got {stages!r}")
        return T

    def add_episode(self, ep: dict) -> int:
        """Append one episode (see the module docstring for the keys); returns its index."""
        if self._closed:
            raise RuntimeError("DatasetWriter is closed")
        T = self._check_episode(ep)
        info = self.info
        idx = int(info["total_episodes"])
        from_index = int(info["total_frames"])
        cursor = info["cursor"]
        staging = self.root / STAGING_DIR
        staging.mkdir(parents=True, exist_ok=True)

        # choose target files (roll over when the current one is full)
        max_frames = int(info.get("omega0_max_frames_per_file", DEFAULT_MAX_FRAMES_PER_FILE))
        data_ci, data_fi, data_rows = self._target(cursor["data"], DATA_PATH, None, info["data_files_size_in_mb"], T, max_frames)
        ep_ci, ep_fi, ep_rows = self._target(cursor["episodes"], EPISODES_PATH, None, info["data_files_size_in_mb"], 1, EPISODES_PER_FILE)
        vid_targets = {
            key: self._target(cursor["videos"][key], VIDEO_PATH, key, info["video_files_size_in_mb"], T, max_frames)
            for key in self.views
        }
        data_path = self.root / DATA_PATH.format(chunk_index=data_ci, file_index=data_fi)
        eps_path = self.root / EPISODES_PATH.format(chunk_index=ep_ci, file_index=ep_fi)
        vid_paths = {k: self.root / VIDEO_PATH.format(video_key=k, chunk_index=c, file_index=f) for k, (c, f, _) in vid_targets.items()}

        # 2. pending marker
        atomic_write_json(
            self.root / PENDING_PATH,
            {
                "episode_index": idx,
                "data": {"path": str(data_path.relative_to(self.root)), "rows_before": data_rows},
                "episodes": {"path": str(eps_path.relative_to(self.root)), "rows_before": ep_rows},
                "videos": {k: {"path": str(vid_paths[k].relative_to(self.root)), "frames_before": vid_targets[k][2]} for k in self.views},
            },
        )

        # 2b. encode views (the slow part) into staging files, outside any shared file
        staged = {}
        for key in self.views:
            path = staging / f"{key}.mp4"
            encode_video(path, np.asarray(ep[key]), self.fps, depth=key == DEPTH_EXO, cfg=self.video_config)
            staged[key] = path

        # 3. frame table
        task = ep[TASK]
        new_task = task not in self.tasks
        task_index = self.tasks.index(task) if not new_task else len(self.tasks)
        frames = self._frame_table(ep, T, idx, from_index, task_index)
        if data_rows:
            old = read_parquet(data_path).slice(0, data_rows)
            frames = pa.concat_tables([old, frames.cast(old.schema)])
        atomic_write_parquet(data_path, frames)

        # 3b. videos
        ep_row: dict = {}
        for key in self.views:
            c, f, n_before = vid_targets[key]
            from_ts = append_video(vid_paths[key], staged[key], n_before, self.fps)
            ep_row[f"videos/{key}/chunk_index"] = c
            ep_row[f"videos/{key}/file_index"] = f
            ep_row[f"videos/{key}/from_timestamp"] = from_ts
            ep_row[f"videos/{key}/to_timestamp"] = from_ts + T / self.fps

        # 4. episode table, tasks, info
        stages = ep.get("stages")
        row = {
            "episode_index": idx,
            "tasks": [task],
            "length": T,
            "data/chunk_index": data_ci,
            "data/file_index": data_fi,
            "dataset_from_index": from_index,
            "dataset_to_index": from_index + T,
            **ep_row,
            "meta/episodes/chunk_index": ep_ci,
            "meta/episodes/file_index": ep_fi,
            "stages/names": list(stages["names"]) if stages else None,
            "stages/completed": [int(x) for x in stages.get("completed", [0] * len(stages["names"]))] if stages else None,
            **episode_stats_columns(
                {
                    **{k: np.asarray(ep[k], dtype=np.float32) for k in _NUMERIC if k in self.features},
                    "timestamp": (np.arange(T) / self.fps).astype(np.float32),
                    "frame_index": np.arange(T),
                    "episode_index": np.full(T, idx),
                    "index": np.arange(from_index, from_index + T),
                    "task_index": np.full(T, task_index),
                },
                images={k: np.asarray(ep[k]) for k in self.views},
            ),
        }
        table = self._episode_table(row)
        if ep_rows:
            old = read_parquet(eps_path).slice(0, ep_rows)
            table = pa.concat_tables([old, table.cast(old.schema)])
        atomic_write_parquet(eps_path, table)
        if new_task:
            self.tasks.append(task)
            atomic_write_parquet(self.root / TASKS_PATH, tasks_table(self.tasks))

        cursor["data"] = [data_ci, data_fi, data_rows + T]
        cursor["episodes"] = [ep_ci, ep_fi, ep_rows + 1]
        for key in self.views:
            c, f, n_before = vid_targets[key]
            cursor["videos"][key] = [c, f, n_before + T]
        info["total_episodes"] = idx + 1
        info["total_frames"] = from_index + T
        info["total_tasks"] = len(self.tasks)
        info["splits"] = {"train": f"0:{idx + 1}"}
        atomic_write_json(self.root / INFO_PATH, info)  # the commit point
        # 5.
        (self.root / PENDING_PATH).unlink()
        shutil.rmtree(staging, ignore_errors=True)
        return idx

    def _target(self, cur: list[int], template: str, key: str | None, limit_mb: float, adding: int, max_units: int) -> tuple[int, int, int]:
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
                elem = pa.int64() if isinstance(leaf, (int, np.integer)) and not isinstance(leaf, bool) else pa.float64()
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
            from omega0.data.stats import write_stats

            write_stats(self.root)

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self._closed = True  # leave the dataset as committed; the next open cleans up


