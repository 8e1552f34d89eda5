"""The ω-HOME on-disk layout (LeRobot v3.0) and its metadata: `DatasetMeta`.

    root/
      meta/info.json                                 schema, fps, totals, path templates,
                                                     + omega0's "embodiment" and "views"
      meta/stats.json                                per-feature min/max/mean/std/count/q01..q99
      meta/tasks.parquet                             task string (pandas index) -> task_index
      meta/episodes/chunk-XXX/file-XXX.parquet       one row per episode: length, tasks, data and
                                                     video locations (videos/<key>/from_timestamp,
                                                     to_timestamp), stage marks, per-episode stats
      data/chunk-XXX/file-XXX.parquet                frames of many episodes, concatenated
      videos/<key>/chunk-XXX/file-XXX.mp4            frames of many episodes, concatenated

A file index runs 0..chunks_size-1 inside a chunk, then the chunk index steps (as LeRobot).
A new data (video) file is started once the current one passes data_files_size_in_mb
(video_files_size_in_mb) or omega0_max_frames_per_file frames.

Crash safety: the writer records `meta/.pending_episode.json` before touching any file for
a new episode and removes it after info.json (the commit point) is replaced. `DatasetMeta`
trusts info.json's totals, so a partial episode is invisible to readers; `DatasetWriter.open`
discards its leftovers (see writer.py).
"""

from __future__ import annotations

import json
import logging
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from omega0.data.keys import ACTION, DEPTH_EXO, SMPL, SMPL_DIM, STATE, VIEW_KEYS
from omega0.embodiment import Embodiment, get_embodiment
from omega0.fileio import atomic_write

log = logging.getLogger(__name__)

CODEBASE_VERSION = "v3.0"
OMEGA0_FORMAT_VERSION = 1
DEFAULT_CHUNK_SIZE = 1000
DEFAULT_DATA_FILE_SIZE_IN_MB = 100
DEFAULT_VIDEO_FILE_SIZE_IN_MB = 200
DEFAULT_MAX_FRAMES_PER_FILE = 9000  # 5 min at 30 fps: bounds the re-mux cost of one append

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
PENDING_PATH = "meta/.pending_episode.json"
STAGING_DIR = "meta/.staging"
CHUNK_FILE_PATTERN = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE_PATTERN + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE_PATTERN + ".mp4"
EPISODES_PATH = EPISODES_DIR + "/" + CHUNK_FILE_PATTERN + ".parquet"

# Columns LeRobot adds to every frame.
INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


def smpl_names() -> list[str]:
    return [f"joint{j}_aa_{c}" for j in range(24) for c in "xyz"] + [f"trans_{c}" for c in "xyz"]


def next_chunk_file(chunk_index: int, file_index: int, chunks_size: int) -> tuple[int, int]:
    if file_index >= chunks_size - 1:
        return chunk_index + 1, 0
    return chunk_index, file_index + 1


# ---------------------------------------------------------------------------------------------
# parquet files


def atomic_write_parquet(path: Path, table: pa.Table) -> None:
    atomic_write(path, lambda tmp: pq.write_table(table, tmp))


def read_parquet(path: Path) -> pa.Table:
    """Read a parquet file; a damaged one raises DatasetError naming the file. Column names and
    string columns are checked here (pyarrow decodes them lazily: a damaged byte in one was a raw
    UnicodeDecodeError wherever the table was used first)."""
    try:
        table = pq.read_table(path)
        table.column_names  # noqa: B018 (decodes every field name)
        for col in table.columns:
            if _holds_strings(col.type):
                col.validate(full=True)  # UTF-8 and offsets
        return table
    except (pa.ArrowException, OSError) as exc:
        raise DatasetError(f"{path}: unreadable parquet file ({exc})") from exc
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: unreadable parquet file (a column name is not UTF-8: {exc.reason} at byte "
                           f"{exc.start})") from None


def _holds_strings(typ: pa.DataType) -> bool:
    if pa.types.is_string(typ) or pa.types.is_large_string(typ):
        return True
    if pa.types.is_list(typ) or pa.types.is_large_list(typ) or pa.types.is_fixed_size_list(typ):
        return _holds_strings(typ.value_type)
    if pa.types.is_struct(typ):
        return any(_holds_strings(typ.field(i).type) for i in range(typ.num_fields))
    return False


def ranges(values, limit: int = 20) -> str:
    """Compact list of integers: [1, 2, 3, 7] -> '1-3, 7' (frames, rows, episodes in messages)."""
    values = np.unique(np.asarray(values, dtype=np.int64))
    parts, start, prev = [], None, None
    for f in values.tolist():
        if start is None:
            start = prev = f
        elif f == prev + 1:
            prev = f
        else:
            parts.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = prev = f
    if start is not None:
        parts.append(f"{start}" if start == prev else f"{start}-{prev}")
    if len(parts) > limit:
        parts = parts[:limit] + [f"... ({len(parts) - limit} more ranges)"]
    return ", ".join(parts)


class DatasetError(ValueError):
    """A dataset on disk is missing something or does not match its metadata."""


# ---------------------------------------------------------------------------------------------
# features


def build_features(
    embodiment: Embodiment, views: tuple[str, ...], image_size: tuple[int, int], has_smpl: bool, video_info: dict
) -> dict[str, dict]:
    h, w = image_size
    features: dict[str, dict] = {}
    for key in views:
        depth = key == DEPTH_EXO
        features[key] = {
            "dtype": "video",
            "shape": [h, w, 1 if depth else 3],
            "names": ["height", "width", "channels"],
            "info": video_info[key],
        }
    features[STATE] = {"dtype": "float32", "shape": [embodiment.state_dim], "names": embodiment.state_names()}
    features[ACTION] = {"dtype": "float32", "shape": [embodiment.action_dim], "names": embodiment.action_names()}
    if has_smpl:
        features[SMPL] = {"dtype": "float32", "shape": [SMPL_DIM], "names": smpl_names()}
    features.update(json.loads(json.dumps(INDEX_FEATURES)))
    return features


def arrow_type(ft: dict) -> pa.DataType:
    base = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
    shape = list(ft["shape"])
    if shape == [1]:
        return base
    if len(shape) == 1:
        return pa.list_(base, shape[0])  # fixed_size_list, as LeRobot (HF datasets List(length=N)) writes
    raise DatasetError(f"feature with shape {shape} is not supported in the frame table")


def hf_features_metadata(features: dict[str, dict]) -> bytes:
    """The `huggingface` schema metadata HF datasets writes, so its loaders know the types."""
    out = {}
    for key, ft in features.items():
        if ft["dtype"] in ("video", "image"):
            continue
        value = {"dtype": ft["dtype"], "_type": "Value"}
        out[key] = value if list(ft["shape"]) == [1] else {"feature": value, "length": int(ft["shape"][0]),
                                                           "_type": "List"}
    return json.dumps({"info": {"features": out}}).encode()


def column_to_numpy(table: pa.Table, key: str, ft: dict, where: str | Path | None = None) -> np.ndarray:
    """A frame-table column as a numpy array (N,) or (N, D) of the feature's dtype. A null row, a
    row of the wrong length or a non-numeric column is a DatasetError naming `where` (the file),
    the column and, when the table's episode_index can say, the episodes."""
    col = table.column(key).combine_chunks()
    dtype = np.dtype(ft["dtype"])
    shape = list(ft["shape"])
    prefix = f"{where}: " if where is not None else ""
    if col.null_count:
        raise DatasetError(f"{prefix}column {key!r} is null in {col.null_count} of {len(col)} rows"
                           f"{_episodes_of_rows(table, col.is_null())}")
    nested = pa.types.is_list(col.type) or pa.types.is_large_list(col.type) or pa.types.is_fixed_size_list(col.type)
    base = col.type.value_type if nested else col.type
    if not (pa.types.is_integer(base) or pa.types.is_floating(base) or pa.types.is_boolean(base)):
        raise DatasetError(f"{prefix}column {key!r} has type {col.type}, expected {ft['dtype']}"
                           + ("" if shape == [1] else " values in a list"))
    if shape == [1]:
        if nested:
            col = col.flatten()
            if len(col) != len(table):
                raise DatasetError(f"{prefix}column {key!r}: expected one value per row, found {len(col)} in "
                                   f"{len(table)} rows")
        if col.null_count:
            raise DatasetError(f"{prefix}column {key!r} holds {col.null_count} null values")
        return col.to_numpy(zero_copy_only=False).astype(dtype, copy=False)
    if nested:
        flat = col.flatten()
        if flat.null_count:
            raise DatasetError(f"{prefix}column {key!r} holds {flat.null_count} null values")
        flat = flat.to_numpy(zero_copy_only=False)
        n = len(col)
        if flat.size != n * shape[0]:
            raise DatasetError(f"{prefix}column {key!r}: expected {shape[0]} values per row, found "
                               f"{flat.size / max(n, 1):g}")
        return flat.reshape(n, shape[0]).astype(dtype, copy=False)  # (N, D)
    raise DatasetError(f"{prefix}column {key!r} has type {col.type}, expected a list of {ft['dtype']}")


def _episodes_of_rows(table: pa.Table, mask) -> str:
    """' (episodes 0-2)' for the rows `mask` selects, when the table's episode_index column can say."""
    if "episode_index" not in table.column_names:
        return ""
    ep = table.column("episode_index").combine_chunks()
    if not pa.types.is_integer(ep.type):
        return ""
    mask = np.asarray(mask, dtype=bool) & ~np.asarray(ep.is_null(), dtype=bool)
    if not mask.any():
        return ""
    found = np.asarray(ep.fill_null(-1).to_numpy(zero_copy_only=False))[mask]
    return f" (episode{'s' if len(np.unique(found)) > 1 else ''} {ranges(found)})"


# ---------------------------------------------------------------------------------------------
# tasks


def tasks_table(tasks: list[str]) -> pa.Table:
    """tasks.parquet as pandas writes it (task strings are the index), so LeRobot reads it."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      "__index_level_0__": pa.array(tasks, pa.large_string())})
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object",
             "metadata": None},
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def read_tasks(path: Path) -> list[str]:
    """meta/tasks.parquet as a list (task_index -> task string). Null or non-integer task indices,
    null or non-string task strings, and indices that are not 0..n-1 each once are a DatasetError
    naming the file and column (a task silently lost here would be lost for good by the next
    writer, which rewrites this file)."""
    table = read_parquet(path)
    names = table.column_names
    text_col = next((c for c in ("task", "__index_level_0__") if c in names), None)
    if text_col is None or "task_index" not in names:
        raise DatasetError(f"{path}: expected columns task_index and task (or a pandas index), found {names}")
    text_name = "task" if text_col == "task" else "task (the pandas index __index_level_0__)"
    idx_col, text_arr = table.column("task_index"), table.column(text_col)
    if not pa.types.is_integer(idx_col.type):
        raise DatasetError(f"{path}: column 'task_index' has type {idx_col.type}, expected integers")
    if not (pa.types.is_string(text_arr.type) or pa.types.is_large_string(text_arr.type)):
        raise DatasetError(f"{path}: column {text_name} has type {text_arr.type}, expected strings")
    for name, col in (("'task_index'", idx_col), (text_name, text_arr)):
        if col.null_count:
            rows = np.flatnonzero(np.asarray(col.is_null().to_numpy(zero_copy_only=False), dtype=bool))
            raise DatasetError(f"{path}: column {name} is null in row{'s' if len(rows) > 1 else ''} {ranges(rows)} "
                               f"(of {len(col)})")
    idx = idx_col.to_pylist()
    text = text_arr.to_pylist()
    out: list[str | None] = [None] * len(idx)
    for i, t in zip(idx, text, strict=True):
        if not 0 <= i < len(idx):
            raise DatasetError(f"{path}: column 'task_index': task_index {i} out of range 0..{len(idx) - 1}")
        if out[i] is not None:
            raise DatasetError(f"{path}: column 'task_index': task_index {i} appears twice ({out[i]!r} and {t!r})")
        out[i] = t
    return out  # type: ignore[return-value]  (every slot filled: n distinct indices in 0..n-1)


# ---------------------------------------------------------------------------------------------
# metadata


@dataclass
class DatasetMeta:
    """What a dataset holds, from meta/ only (no frame data is read)."""

    root: Path
    info: dict
    episodes: list[dict]
    tasks: list[str]
    embodiment: Embodiment
    stats: dict | None = None
    partial_episode: int | None = None  # an uncommitted episode found on disk (ignored)
    warnings: list[str] = field(default_factory=list)

    @classmethod
    def load(cls, root: str | Path, embodiment: str | Embodiment | None = None) -> DatasetMeta:
        """Load meta/ of a dataset. `embodiment` names the robot when info.json lacks it (a dataset
        another tool wrote); its state and action dimensions must match the dataset's."""
        root = Path(root)
        info_path = root / INFO_PATH
        if not info_path.exists():
            raise FileNotFoundError(f"{info_path}: not a LeRobot v3.0 dataset (no meta/info.json)")
        info = read_json(info_path)
        problems = info_problems(info)
        if problems:
            raise DatasetError(f"{info_path}: {problems[0]}" + (f" (and {len(problems) - 1} more problems; "
                               "`omega0 data validate` lists them)" if len(problems) > 1 else ""))
        emb = _resolve_embodiment(info, embodiment, info_path)
        tasks = read_tasks(root / TASKS_PATH) if (root / TASKS_PATH).exists() else []
        episodes = _read_episodes(root, info)
        meta = cls(root=root, info=info, episodes=episodes, tasks=tasks, embodiment=emb)
        pending = root / PENDING_PATH
        if pending.exists():
            try:
                p = json.loads(pending.read_text())
                ep = int(p["episode_index"])
            except (json.JSONDecodeError, KeyError, ValueError):
                ep = info["total_episodes"]
            if ep >= info["total_episodes"]:
                meta.partial_episode = ep
                msg = (f"{root}: episode {ep} was not finished (a writer stopped mid-episode); it is ignored, and "
                       "DatasetWriter.open discards it")
                meta.warnings.append(msg)
                log.warning(msg)
                if len(tasks) > int(info.get("total_tasks", len(tasks))):
                    meta.tasks = tasks[: int(info["total_tasks"])]  # a task added by the unfinished episode
        if (root / STATS_PATH).exists():
            try:
                meta.stats = read_json(root / STATS_PATH)
            except DatasetError as exc:
                meta.warnings.append(f"{exc}; stats ignored")
        return meta

    # --- summary properties (the contract)
    @property
    def fps(self) -> int:
        return int(self.info["fps"])

    @property
    def features(self) -> dict[str, dict]:
        return self.info["features"]

    @property
    def views(self) -> tuple[str, ...]:
        """Camera features present (video, or LeRobot's PNG-in-parquet "image"), omega0's order first
        (ego, exo, exo depth), then any others."""
        vids = [k for k, ft in self.features.items() if ft.get("dtype") in ("video", "image")]
        ordered = [k for k in VIEW_KEYS if k in vids] + [k for k in vids if k not in VIEW_KEYS]
        return tuple(ordered)

    @property
    def video_keys(self) -> tuple[str, ...]:
        return tuple(k for k in self.views if self.features[k]["dtype"] == "video")

    @property
    def image_keys(self) -> tuple[str, ...]:
        """Views stored as encoded images inside the frame table (LeRobot `use_videos=False`)."""
        return tuple(k for k in self.views if self.features[k]["dtype"] == "image")

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def num_frames(self) -> int:
        return int(sum(ep["length"] for ep in self.episodes))

    @property
    def has_smpl(self) -> bool:
        return SMPL in self.features

    @property
    def image_size(self) -> tuple[int, int] | None:
        for key in self.views:
            h, w = self.features[key]["shape"][:2]
            return int(h), int(w)
        return None

    def is_depth(self, key: str) -> bool:
        ft = self.features[key]
        return bool(ft.get("info", {}).get("video.is_depth_map", False)) or key == DEPTH_EXO

    def data_file(self, chunk_index: int, file_index: int) -> Path:
        rel = self.info["data_path"].format(chunk_index=chunk_index, file_index=file_index)
        return self.root / _inside(rel, f"{self.root / INFO_PATH}: field 'data_path'")

    def video_file(self, key: str, chunk_index: int, file_index: int) -> Path:
        template = self.info.get("video_path") or VIDEO_PATH
        rel = template.format(video_key=key, chunk_index=chunk_index, file_index=file_index)
        return self.root / _inside(rel, f"{self.root / INFO_PATH}: field 'video_path' (video key {key!r})")

    def episode_video(self, episode_index: int, key: str) -> tuple[Path, float]:
        """(file, from_timestamp) of an episode's frames of video `key`."""
        ep = self.episodes[episode_index]
        try:
            path = self.video_file(key, int(ep[f"videos/{key}/chunk_index"]), int(ep[f"videos/{key}/file_index"]))
            return path, float(ep[f"videos/{key}/from_timestamp"])
        except KeyError as exc:
            raise DatasetError(f"{self.root}: episode {episode_index} has no location for video {key!r} "
                               f"({exc})") from None

    def summary(self) -> str:
        lines = [
            f"dataset      {self.root}",
            f"format       LeRobot {self.info.get('codebase_version')} (omega0 format "
            f"{self.info.get('omega0_format_version', '-')})",
            f"embodiment   {self.embodiment.name} (state {self.embodiment.state_dim}, action "
            f"{self.embodiment.action_dim})"
            + ("" if self.info.get("embodiment") else "  [given; not in info.json]"),
            f"robot_type   {self.info.get('robot_type')}",
            f"fps          {self.fps}",
            f"episodes     {self.num_episodes}",
            f"frames       {self.num_frames} ({self.num_frames / max(self.fps, 1):.1f} s)",
            f"tasks        {len(self.tasks)}",
        ]
        for key in self.views:
            ft = self.features[key]
            vi = ft.get("info", {})
            enc = ("images in parquet" if ft["dtype"] == "image"
                   else f"{vi.get('video.codec')} {vi.get('video.pix_fmt')}")
            lines.append(f"view         {key}: {ft['shape']} {enc}" + (" (depth)" if self.is_depth(key) else ""))
        lines.append(f"smpl         {'yes' if self.has_smpl else 'no'}")
        lines.append(f"stats        {'meta/stats.json' if self.stats else 'none (run `omega0 data stats`)'}")
        for t in self.tasks[:10]:
            lines.append(f"  task: {printable(t)}")
        if len(self.tasks) > 10:
            lines.append(f"  ... and {len(self.tasks) - 10} more tasks")
        lines.extend(f"warning      {w}" for w in self.warnings)
        return "\n".join(lines)


def printable(text: Any) -> str:
    """`text` safe to print on a terminal: control and format characters (ESC sequences, NUL,
    U+202E right-to-left override, ...) are shown as escapes; everything else is kept."""
    text = str(text)
    if all(unicodedata.category(c)[0] != "C" for c in text):
        return text
    return "".join(c if unicodedata.category(c)[0] != "C" else c.encode("unicode_escape").decode("ascii")
                   for c in text)


def read_json(path: Path) -> Any:
    """A metadata JSON file, or a `DatasetError` naming it (invalid, not UTF-8, or nested too deeply
    to parse: a 100k-deep info.json was a RecursionError)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: invalid JSON ({exc})") from None
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except RecursionError:
        raise DatasetError(f"{path}: JSON nested too deeply to parse") from None


def path_escape(rel: str) -> str | None:
    """Why the relative path `rel` (from a metadata template) would leave the dataset root, or None.
    The check is lexical: absolute paths, drive letters and '..' parts are refused (a symlink inside
    the dataset is the dataset owner's choice and is followed)."""
    if not rel:
        return "is empty"
    if "\0" in rel:
        return "contains a NUL character"
    if rel.startswith(("/", "\\")) or (len(rel) > 1 and rel[1] == ":"):
        return f"{rel!r} is an absolute path"
    if ".." in rel.replace("\\", "/").split("/"):
        return f"{rel!r} leads outside the dataset root ('..')"
    return None


def _inside(rel: str, where: str) -> str:
    why = path_escape(rel)
    if why is not None:
        raise DatasetError(f"{where}: {why}; every path in the metadata must stay inside the dataset")
    return rel


def info_problems(info: Any) -> list[str]:
    """What is wrong with the values of a parsed meta/info.json, one message per field
    (empty when nothing is); values are checked before anything divides by or formats with them."""
    if not isinstance(info, dict):
        return [f"must be a JSON object, got a JSON {type(info).__name__}"]
    version = str(info.get("codebase_version", ""))
    problems = []
    if not version.startswith("v3."):
        problems.append(f"codebase_version {version!r} is not v3.x (convert it with LeRobot first)")
    for req in ("fps", "features", "data_path", "total_episodes", "total_frames"):
        if req not in info:
            problems.append(f"missing {req!r}")
    fps = info.get("fps", 1)
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps < float("inf"):
        problems.append(f"field 'fps': must be a positive number, got {fps!r}")
    for key in ("total_episodes", "total_frames", "total_tasks", "chunks_size"):
        v = info.get(key, 0)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            problems.append(f"field {key!r}: must be a non-negative integer, got {v!r}")
    feats = info.get("features", {})
    for key, fields in (("data_path", {"chunk_index": 0, "file_index": 0}),
                        ("video_path", {"video_key": "k", "chunk_index": 0, "file_index": 0})):
        template = info.get(key)
        if template is None:
            continue
        try:
            if not isinstance(template, str):
                raise TypeError(f"must be a string, got {template!r}")
            template.format(**fields)
        except (KeyError, IndexError, ValueError, TypeError, AttributeError) as exc:
            detail = f"unknown placeholder {exc}" if isinstance(exc, (KeyError, IndexError)) else str(exc)
            problems.append(f"field {key!r}: {template!r} is not a path template with {sorted(fields)} "
                            f"placeholders ({detail})")
            continue
        keys = [k for k, ft in feats.items() if isinstance(ft, dict) and ft.get("dtype") == "video"] \
            if key == "video_path" and isinstance(feats, dict) else ["k"]
        for vkey in keys or ["k"]:
            why = path_escape(template.format(**{**fields, "video_key": vkey}) if key == "video_path"
                              else template.format(**fields))
            if why is not None:
                problems.append(f"field {key!r}: {why}; every path in the metadata must stay inside the dataset"
                                + (f" (video key {vkey!r})" if key == "video_path" and vkey != "k" else ""))
                break
    feats = info.get("features", {})
    if not isinstance(feats, dict):
        problems.append(f"field 'features': must be an object of features, got {type(feats).__name__}")
        feats = {}
    for key, ft in feats.items():
        if not isinstance(ft, dict) or not isinstance(ft.get("dtype"), str) or "shape" not in ft:
            problems.append(f"field 'features.{key}': needs a dtype (string) and a shape")
            continue
        shape = ft["shape"]
        if not (isinstance(shape, list) and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0
                                               for d in shape)):
            problems.append(f"field 'features.{key}.shape': must be a list of non-negative integers, got {shape!r}")
    emb = info.get("embodiment")
    if emb is not None and not isinstance(emb, str):
        problems.append(f"field 'embodiment': must be a string, got {emb!r}")
    return problems


def _resolve_embodiment(info: dict, embodiment: str | Embodiment | None, info_path: Path) -> Embodiment:
    name = info.get("embodiment")
    try:
        given = embodiment if embodiment is None or isinstance(embodiment, Embodiment) else get_embodiment(embodiment)
    except KeyError as exc:
        raise DatasetError(f"embodiment {embodiment!r} (given): {exc.args[0] if exc.args else exc}") from None
    if given is not None:
        emb = given
        if name and name != emb.name:
            raise DatasetError(f"{info_path}: dataset embodiment is {name!r}, but {emb.name!r} was given")
    elif name:
        try:
            emb = get_embodiment(name)
        except KeyError as exc:
            raise DatasetError(f"{info_path}: field 'embodiment': {exc.args[0] if exc.args else exc}") from None
    else:
        raise DatasetError(
            f"{info_path}: info.json names no embodiment (a dataset written by another tool); "
            "give one, e.g. embodiment='g1_inspire' (or --embodiment on the command line)"
        )
    feats = info["features"]
    for key, want in ((STATE, emb.state_dim), (ACTION, emb.action_dim)):
        if key not in feats:
            raise DatasetError(f"{info_path}: feature {key!r} is missing")
        got = int(np.prod(feats[key]["shape"]))
        if got != want:
            raise DatasetError(
                f"{info_path}: feature {key!r} has {got} dimensions but embodiment {emb.name!r} needs {want}"
            )
    return emb


def read_episode_stats(root: str | Path, keys) -> list[dict[str, dict]]:
    """Per episode (in order), the episode table's stored statistics of `keys`: {key: {stat: value}}
    (the `stats/<key>/<stat>` columns, as the writer computed them)."""
    root = Path(root)
    info = read_json(root / INFO_PATH)
    problems = info_problems(info)
    if problems:
        raise DatasetError(f"{root / INFO_PATH}: {problems[0]}")
    rows = _read_episodes(root, info, stats=True)
    return [{k: {c.split("/", 2)[2]: v for c, v in r.items() if c.startswith(f"stats/{k}/")} for k in keys}
            for r in rows]


# Episode-table columns every reader needs (integers), and those of each video view (LeRobot v3.0).
EPISODE_INT_COLUMNS = ("episode_index", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
                       "dataset_to_index")
VIDEO_LOCATION_COLUMNS = ("chunk_index", "file_index", "from_timestamp")


def _is_list_of(typ: pa.DataType, pred) -> bool:
    return (pa.types.is_list(typ) or pa.types.is_large_list(typ) or pa.types.is_fixed_size_list(typ)) \
        and pred(typ.value_type)


def _is_str(typ: pa.DataType) -> bool:
    return pa.types.is_string(typ) or pa.types.is_large_string(typ)


def episode_table_problems(table: pa.Table, video_keys=()) -> list[tuple[int | None, str, str]]:
    """What is wrong with the columns of one meta/episodes parquet file, as (episode or None, column,
    message): a required column missing, of the wrong type, or null in some rows; a non-finite video
    timestamp. Checked before any row is read, so no reader meets a None or a string where it
    expects a number. Optional columns (tasks, stages/*) are checked when present; a null
    stages/names is an episode without stage marks."""
    names = table.column_names
    problems: list[tuple[int | None, str, str]] = []
    ep_col = table.column("episode_index").combine_chunks() if "episode_index" in names else None
    ep_ok = ep_col is not None and pa.types.is_integer(ep_col.type)

    def episodes_of(mask: np.ndarray) -> tuple[int | None, str]:
        """(the one episode, '') or (None, ' (episodes 0-2)' / ' (rows 3, 5)') for the rows in `mask`."""
        rows = np.flatnonzero(mask)
        if ep_ok:
            null = np.asarray(ep_col.is_null().to_numpy(zero_copy_only=False), dtype=bool)
            eps = np.asarray(ep_col.fill_null(-1).to_numpy(zero_copy_only=False))[rows[~null[rows]]]
            if len(eps) == len(rows):
                if len(np.unique(eps)) == 1:
                    return int(eps[0]), ""
                return None, f" (episodes {ranges(eps)})"
        return None, f" (row{'s' if len(rows) > 1 else ''} {ranges(rows)} of {len(table)})"

    def null_rows(key: str) -> None:
        col = table.column(key).combine_chunks()
        if col.null_count:
            e, where = episodes_of(np.asarray(col.is_null().to_numpy(zero_copy_only=False), dtype=bool))
            problems.append((e, key, f"is null{where}"))

    _check_number_columns(table, video_keys, problems, episodes_of, null_rows)
    _check_list_columns(table, problems, null_rows)
    _check_stage_columns(table, problems, episodes_of)
    return problems


def _check_number_columns(table: pa.Table, video_keys, problems: list, episodes_of, null_rows) -> None:
    """The integer columns every reader needs and each view's video location: present, typed, not null."""
    names = table.column_names
    required = list(EPISODE_INT_COLUMNS) + [f"videos/{k}/{c}" for k in video_keys for c in VIDEO_LOCATION_COLUMNS]
    for key in required:
        if key not in names:
            if not key.startswith("videos/"):  # a view's missing location is named per episode where it is used
                problems.append((None, key, "is missing"))
            continue
        typ = table.schema.field(key).type
        timestamp = key.endswith("_timestamp")
        if not (pa.types.is_integer(typ) or (timestamp and pa.types.is_floating(typ))):
            problems.append((None, key, f"has type {typ}, expected {'a number' if timestamp else 'an integer'} "
                                        "per episode"))
            continue
        null_rows(key)
        if timestamp and pa.types.is_floating(typ):
            vals = np.asarray(table.column(key).combine_chunks().fill_null(0.0).to_numpy(zero_copy_only=False))
            bad = ~np.isfinite(vals)
            if bad.any():
                e, where = episodes_of(bad)
                problems.append((e, key, f"is NaN/inf{where}"))


def _check_list_columns(table: pa.Table, problems: list, null_rows) -> None:
    """The optional list columns (tasks, stages/names, stages/completed), where present: typed, no null element."""
    names = table.column_names
    for key, pred in (("tasks", _is_str), ("stages/names", _is_str), ("stages/completed", pa.types.is_integer)):
        if key not in names:
            continue
        typ = table.schema.field(key).type
        if not _is_list_of(typ, pred):
            problems.append((None, key, f"has type {typ}, expected a list of "
                                        f"{'integers' if key == 'stages/completed' else 'strings'} per episode"))
            continue
        if key == "tasks":
            null_rows(key)
        flat = table.column(key).combine_chunks().flatten()
        if flat.null_count:
            problems.append((None, key, f"holds {flat.null_count} null list elements"))


def _check_stage_columns(table: pa.Table, problems: list, episodes_of) -> None:
    """stages/completed present and not null wherever stages/names names stages."""
    names = table.column_names
    if "stages/names" not in names or any(k == "stages/names" for _, k, _ in problems):
        return
    has_names = ~np.asarray(table.column("stages/names").combine_chunks().is_null().to_numpy(
        zero_copy_only=False), dtype=bool)
    if "stages/completed" not in names:
        if has_names.any():
            problems.append((None, "stages/completed", "is missing (stages/names has stage names)"))
    elif not any(k == "stages/completed" for _, k, _ in problems):
        done = np.asarray(table.column("stages/completed").combine_chunks().is_null().to_numpy(
            zero_copy_only=False), dtype=bool)
        if (has_names & done).any():
            e, where = episodes_of(has_names & done)
            problems.append((e, "stages/completed", f"is null where stages/names is not{where}"))


def format_episode_problem(episode: int | None, column: str, message: str) -> str:
    return (f"episode {episode}: " if episode is not None else "") + f"column {column!r} {message}"


def _read_episodes(root: Path, info: dict, stats: bool = False,
                   problems: list[tuple[Path, int | None, str, str]] | None = None) -> list[dict]:
    """The episode table's rows, sorted, for the committed episodes. A damaged file (unreadable, or a
    column missing, mistyped or null: `episode_table_problems`) is a DatasetError naming the file, the
    episode where known and the column; given a `problems` list, every such problem of every file is
    appended to it as (file, episode, column, message) instead, and the rows are [] if there were any
    (validate reports them all)."""
    files = sorted((root / EPISODES_DIR).glob("chunk-*/file-*.parquet"))
    feats = info.get("features") if isinstance(info.get("features"), dict) else {}
    video_keys = [k for k, ft in feats.items() if isinstance(ft, dict) and ft.get("dtype") == "video"]
    rows: list[dict] = []
    damaged = False
    for path in files:
        try:
            table = read_parquet(path)
        except DatasetError as exc:
            if problems is None:
                raise
            problems.append((path, None, "", str(exc).removeprefix(f"{path}: ")))
            damaged = True
            continue
        found = episode_table_problems(table, video_keys)
        if found:
            damaged = True
            if problems is None:
                more = f" (and {len(found) - 1} more problems; `omega0 data validate` lists them)" if len(found) > 1 \
                    else ""
                raise DatasetError(f"{path}: {format_episode_problem(*found[0])}{more}")
            problems.extend((path, *p) for p in found)
            continue
        keep = [c for c in table.column_names if stats or not c.startswith("stats/")]
        rows.extend(table.select(keep).to_pylist())
    if damaged:
        return []
    total = int(info["total_episodes"])
    rows = [r for r in rows if r["episode_index"] < total]  # rows past the commit point: partial
    rows.sort(key=lambda r: r["episode_index"])
    if [r["episode_index"] for r in rows] != list(range(total)):
        found = [r["episode_index"] for r in rows]
        raise DatasetError(f"{root / EPISODES_DIR}: info.json lists {total} episodes but the episode table has "
                           f"{found[:20]}")
    for r in rows:
        tasks = r.get("tasks") or []
        r["task"] = tasks[0] if tasks else ""
        names, done = r.get("stages/names"), r.get("stages/completed")
        r["stages"] = {"names": list(names), "completed": [int(x) for x in done]} if names is not None else None
    return rows
