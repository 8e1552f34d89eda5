"""`validate_dataset`: check a LeRobot v3.0 / ω-HOME dataset and report every problem.

Checks: info.json schema (version, fps, features with dtype/shape), the embodiment's state and
action dimensions, the episode and task tables, every data file (readable, columns present,
vector dimensions per row, NaN/inf per field, hand commands in [0, 1], frame_index/index/
episode_index consistent, timestamps monotonic at the declared fps), and every view's frames
per episode (file present, one frame at each expected timestamp, frame size and pixel format).
Also: each stored column's type is the dtype info.json declares (a float16 or int64 column declared
float32 is an error, not a silent cast); every value is finite and within +-`MAX_ABS_VALUE` (a latent
of 1e38 is corruption: its square overflows the statistics); timestamps are finite; and
meta/stats.json, when present, is an object whose statistics are finite lists of the features' sizes.
Damaged tables are reported, never raised: an unreadable parquet file (also a column name or string
that is not UTF-8), a required episode-table column missing, mistyped or null (named by file, episode
where known, and column), a null or duplicated task index, null rows in a frame-table column.
Paths built from info.json's `data_path`/`video_path` must stay inside the dataset root.
Videos are decoded in part by default: `SAMPLED_GROUPS` evenly spaced keyframe groups per file
(a corrupt packet outside them is missed; `decode=True`, `--decode`, decodes every frame).
Each problem names the file, episode, frame(s) and field; nothing stops at the first one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from omega0.data.format import (
    EPISODES_DIR,
    INFO_PATH,
    PENDING_PATH,
    STATS_PATH,
    TASKS_PATH,
    DatasetError,
    DatasetMeta,
    _read_episodes,
    _resolve_embodiment,
    info_problems,
    ranges,
    read_json,
    read_parquet,
    read_tasks,
)
from omega0.data.keys import ACTION, SMPL, SMPL_DIM, STATE
from omega0.embodiment import HAND_COMMAND_DIM, LATENT_DIM, Embodiment

TIMESTAMP_TOLERANCE_S = 1e-4  # as LeRobot's default tolerance_s
SAMPLED_GROUPS = 8  # keyframe groups (keyframe up to the next one) decoded per video file by default
MAX_ABS_VALUE = 1e6  # |state|, |action|, |smpl| beyond this is corruption (radians, metres, latents are O(1..100))


@dataclass
class Problem:
    level: str  # "error" | "warning"
    message: str
    file: str | None = None
    episode: int | None = None
    frames: str | None = None  # "12" or "3-7, 9"
    field: str | None = None

    def __str__(self) -> str:
        where = []
        if self.file:
            where.append(self.file)
        if self.episode is not None:
            where.append(f"episode {self.episode}")
        if self.frames is not None:
            where.append(f"frame {self.frames}" if self.frames.isdigit() else f"frames {self.frames}")
        if self.field:
            where.append(f"field {self.field}")
        if where:
            return f"{self.level.upper()}: {', '.join(where)}: {self.message}"
        return f"{self.level.upper()}: {self.message}"


@dataclass
class ValidationReport:
    root: str
    problems: list[Problem] = field(default_factory=list)
    checked_episodes: int = 0
    checked_frames: int = 0
    video_check: str | None = None  # how much of the videos was decoded

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.level == "error"]

    @property
    def warnings(self) -> list[Problem]:
        return [p for p in self.problems if p.level == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors

    def error(self, message: str, **where) -> None:
        self.problems.append(Problem("error", message, **where))

    def warn(self, message: str, **where) -> None:
        self.problems.append(Problem("warning", message, **where))

    def to_dict(self) -> dict:
        return {"root": self.root, "ok": self.ok, "errors": len(self.errors), "warnings": len(self.warnings),
                "checked_episodes": self.checked_episodes, "checked_frames": self.checked_frames,
                "video_check": self.video_check,
                "problems": [asdict(p) for p in self.problems]}

    def format(self) -> str:
        lines = [str(p) for p in self.problems]
        if self.video_check:
            lines.append(f"videos: {self.video_check}")
        verdict = "OK" if self.ok else "INVALID"
        lines.append(
            f"{verdict}: {self.root}: {self.checked_episodes} episodes, {self.checked_frames} frames checked; "
            f"{len(self.errors)} errors, {len(self.warnings)} warnings"
        )
        return "\n".join(lines)


_ranges = ranges  # compact frame list: [1,2,3,7] -> '1-3, 7'


def _rel(path: Path, root: Path) -> str:
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)


def _report_nulls(null: np.ndarray, key: str, rep: ValidationReport, rel: str, ep_of_row: np.ndarray,
                  fr_of_row: np.ndarray | None, message: str = "null") -> None:
    """One error per episode with null rows in column `key` (its frames, where frame_index says);
    rows whose episode_index is itself null (-1 in `ep_of_row`) are reported once without an episode."""
    for e in np.unique(ep_of_row[null]):
        sel = null & (ep_of_row == e)
        frames = fr_of_row[sel] if fr_of_row is not None else np.zeros(0, np.int64)
        frames = frames[frames >= 0]
        rep.error(message if e >= 0 else f"{message} ({int(sel.sum())} rows of no episode)", file=rel, field=key,
                  episode=int(e) if e >= 0 else None, frames=_ranges(frames) if len(frames) else None)


def _vector_column(table: pa.Table, key: str, dim: int, rep: ValidationReport, rel: str, ep_of_row, fr_of_row):
    """(N, dim) float64 array of a list column, with NaN rows where the row is malformed or null (and
    then also the mask of those rows); None when the column cannot be read as vectors."""
    col = table.column(key).combine_chunks()
    n = len(col)
    nested = pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type) or pa.types.is_large_list(col.type)
    if nested and not (pa.types.is_floating(col.type.value_type) or pa.types.is_integer(col.type.value_type)):
        rep.error(f"has type {col.type}, expected a list of floats", file=rel, field=key)
        return None
    null = np.asarray(col.is_null().to_numpy(zero_copy_only=False), dtype=bool)
    _report_nulls(null, key, rep, rel, ep_of_row, fr_of_row, "null (no values)")
    if pa.types.is_fixed_size_list(col.type):
        if col.type.list_size != dim:
            rep.error(f"has {col.type.list_size} values per frame, expected {dim}", file=rel, field=key)
            return None
        if not null.any():
            flat = col.flatten().to_numpy(zero_copy_only=False).astype(np.float64)
            return flat.reshape(n, dim)
        out = np.full((n, dim), np.nan)
        ok_rows = np.flatnonzero(~null)
        if len(ok_rows):
            vals = col.take(pa.array(ok_rows)).flatten().to_numpy(zero_copy_only=False).astype(np.float64)
            out[ok_rows] = vals.reshape(len(ok_rows), dim)
        return out, null
    if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        lengths = pc.fill_null(col.value_lengths(), dim).to_numpy(zero_copy_only=False).astype(np.int64)
        bad = lengths != dim  # a null row is reported above
        if bad.any():
            for e in np.unique(ep_of_row[bad]):
                sel = bad & (ep_of_row == e)
                got = sorted(set(lengths[sel].tolist()))
                rep.error(f"has {got} values per frame, expected {dim}", file=rel, episode=int(e),
                          frames=_ranges(fr_of_row[sel]), field=key)
        out = np.full((n, dim), np.nan)
        ok_rows = np.flatnonzero(~bad & ~null)
        if len(ok_rows):
            vals = col.take(pa.array(ok_rows)).flatten().to_numpy(zero_copy_only=False).astype(np.float64)
            out[ok_rows] = vals.reshape(len(ok_rows), dim)
        return out, bad | null
    rep.error(f"has type {col.type}, expected a list of floats", file=rel, field=key)
    return None


def validate_dataset(
    root: str | Path, embodiment: str | Embodiment | None = None, check_videos: bool = True, decode: bool = False,
    sample_groups: int = SAMPLED_GROUPS,
) -> ValidationReport:
    """Check everything listed in the module docstring. Videos: the packet index of every file,
    and `sample_groups` evenly spaced keyframe groups per file decoded (0: none); `decode`
    decodes every frame instead."""
    root = Path(root)
    rep = ValidationReport(str(root))
    info_path = root / INFO_PATH
    if not info_path.exists():
        rep.error("missing (not a LeRobot v3.0 dataset)", file=INFO_PATH)
        return rep
    try:
        info = read_json(info_path)
    except DatasetError as exc:
        rep.error(str(exc).removeprefix(f"{info_path}: "), file=INFO_PATH)
        return rep
    # ---- schema
    for problem in info_problems(info):
        rep.error(problem, file=INFO_PATH)
    if rep.errors:
        return rep
    try:
        emb = _resolve_embodiment(info, embodiment, info_path)
    except (DatasetError, KeyError) as exc:
        rep.error(str(exc), file=INFO_PATH)
        return rep
    if (root / PENDING_PATH).exists():
        rep.warn("an episode was left unfinished by a writer; it is ignored by readers and discarded by "
                 "DatasetWriter.open", file=PENDING_PATH)
    if not (root / STATS_PATH).exists():
        rep.warn("no meta/stats.json (run `omega0 data stats`)", file=STATS_PATH)
    # ---- tables
    tasks: list[str] = []
    tasks_read = False
    try:
        tasks = read_tasks(root / TASKS_PATH)
        tasks_read = True
    except (DatasetError, FileNotFoundError) as exc:
        rep.error(str(exc).removeprefix(f"{root / TASKS_PATH}: "), file=TASKS_PATH)
    damaged: list[tuple[Path, int | None, str, str]] = []
    try:
        episodes = _read_episodes(root, info, problems=damaged)
    except DatasetError as exc:
        rep.error(str(exc), file=EPISODES_DIR)
        return rep
    for path, e, column, message in damaged:
        rep.error(message, file=_rel(path, root), episode=e, field=column or None)
    if damaged:  # the frames cannot be matched to episodes; what was found so far is reported
        return rep
    n_tasks = int(info.get("total_tasks", len(tasks)))
    if len(tasks) > n_tasks and (root / PENDING_PATH).exists():
        rep.warn(f"{len(tasks) - n_tasks} task(s) added by the unfinished episode (ignored)", file=TASKS_PATH)
        tasks = tasks[:n_tasks]
    elif tasks_read and len(tasks) != n_tasks:
        rep.error(f"info.json total_tasks is {info.get('total_tasks')} but tasks.parquet has {len(tasks)}",
                  file=TASKS_PATH)
    expect_from = 0
    for ep in episodes:
        e = int(ep["episode_index"])
        if int(ep["length"]) <= 0:
            rep.error("has no frames", episode=e)
        start, stop = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        if start != expect_from or stop - start != int(ep["length"]):
            rep.error(f"frame range {ep['dataset_from_index']}:{ep['dataset_to_index']} does not follow the previous "
                      f"episode / match length {ep['length']}", episode=e)
        expect_from = int(ep["dataset_to_index"])
        if tasks and ep["task"] not in tasks:
            rep.error(f"task {ep['task']!r} is not in tasks.parquet", episode=e)
        st = ep.get("stages")
        if st is not None and (len(st["names"]) != len(st["completed"])
                               or any(c not in (0, 1) for c in st["completed"])):
            rep.error(f"stage marks {st} are not one 0/1 per stage", episode=e, field="stages")
    if expect_from != int(info["total_frames"]):
        rep.error(f"total_frames is {info['total_frames']} but the episodes hold {expect_from}", file=INFO_PATH)
    meta = DatasetMeta(root=root, info=info, episodes=episodes, tasks=tasks, embodiment=emb)
    if (root / STATS_PATH).exists():
        _check_stats_json(meta, rep)
    _check_frames(meta, rep)
    if check_videos:
        _check_videos(meta, rep, decode=decode, sample_groups=sample_groups)
    rep.checked_episodes = len(episodes)
    return rep


def _check_frames(meta: DatasetMeta, rep: ValidationReport) -> None:
    emb, feats = meta.embodiment, meta.features
    dims = {STATE: emb.state_dim, ACTION: emb.action_dim}
    if SMPL in feats:
        dims[SMPL] = SMPL_DIM
    for key, d in dims.items():
        got = int(np.prod(feats[key]["shape"]))
        if got != d:
            rep.error(f"info.json declares {got} dimensions, embodiment {emb.name!r} needs {d}", file=INFO_PATH,
                      field=key)
    by_file: dict[tuple[int, int], list[dict]] = {}
    for ep in meta.episodes:
        by_file.setdefault((int(ep["data/chunk_index"]), int(ep["data/file_index"])), []).append(ep)
    total = meta.num_episodes
    for (ci, fi), eps in by_file.items():
        path = meta.data_file(ci, fi)
        rel = str(path.relative_to(meta.root))
        if not path.exists():
            rep.error(f"missing (holds episodes {[e['episode_index'] for e in eps]})", file=rel)
            continue
        try:
            table = read_parquet(path)
        except DatasetError as exc:
            rep.error(f"unreadable parquet file, episodes {[e['episode_index'] for e in eps]} cannot be checked "
                      f"({exc.__cause__ or exc})", file=rel)
            continue
        need = list(dims) + ["timestamp", "frame_index", "episode_index", "index", "task_index"]
        missing = [k for k in need if k not in table.column_names]
        if missing:
            rep.error(f"columns {missing} missing", file=rel)
            continue
        scalars = {key: _scalar_column(table, key, rep, rel) for key in INDEX_COLUMNS}
        if any(v is None for v in scalars.values()):
            continue  # not numbers: reported, and the rows cannot be matched to episodes
        ep_f, fr_f = scalars["episode_index"], scalars["frame_index"]
        null = {key: np.asarray(table.column(key).combine_chunks().is_null().to_numpy(zero_copy_only=False), dtype=bool)
                for key in INDEX_COLUMNS}
        known = np.isfinite(ep_f) & (np.abs(ep_f) < 2**62)  # (beyond: no int64 for it)
        ep_of_row = np.where(known, ep_f, -1).astype(np.int64)  # -1: a row no episode can claim
        fr_of_row = np.where(np.isfinite(fr_f) & (np.abs(fr_f) < 2**62), fr_f, -1).astype(np.int64)
        if null["episode_index"].any():
            rows = np.flatnonzero(null["episode_index"])
            rep.error(f"null in row{'s' if len(rows) > 1 else ''} {_ranges(rows)} of {len(table)} (rows of no "
                      "episode)", file=rel, field="episode_index")
        for key in ("frame_index", "timestamp", "index", "task_index"):
            _report_nulls(null[key], key, rep, rel, ep_of_row, None if key == "frame_index" else fr_of_row)
        ts, idx, task_idx = scalars["timestamp"], scalars["index"], scalars["task_index"]
        committed = known & (ep_of_row < total)
        if (known & ~committed).any():
            rep.warn(f"{int((known & ~committed).sum())} rows of uncommitted episodes "
                     f"{sorted(set(ep_of_row[known & ~committed].tolist()))} (ignored)", file=rel)
        for key in [*dims, "timestamp", "frame_index", "episode_index", "index", "task_index"]:
            _check_column_type(table, key, feats.get(key), rep, rel)
        bad_ts = ~np.isfinite(ts) & committed & ~null["timestamp"]
        for e in np.unique(ep_of_row[bad_ts]):
            sel = bad_ts & (ep_of_row == e)
            rep.error("NaN/inf timestamp", file=rel, episode=int(e), frames=_ranges(fr_of_row[sel]), field="timestamp")
        for key, d in dims.items():
            res = _vector_column(table, key, d, rep, rel, ep_of_row, fr_of_row)
            if res is None:
                continue
            vals, malformed = res if isinstance(res, tuple) else (res, np.zeros(len(ep_of_row), bool))
            bad = ~np.isfinite(vals) & ~malformed[:, None]  # (N, D)
            for dim in np.unique(np.nonzero(bad)[1]):
                rows = bad[:, dim] & committed
                for e in np.unique(ep_of_row[rows]):
                    sel = rows & (ep_of_row == e)
                    kinds = ("NaN" if np.isnan(vals[sel, dim]).all()
                             else "inf" if np.isinf(vals[sel, dim]).all() else "NaN/inf")
                    rep.error(f"{kinds} value", file=rel, episode=int(e), frames=_ranges(fr_of_row[sel]),
                              field=f"{key}[{dim}]")
            with np.errstate(invalid="ignore"):
                huge = (np.abs(vals) > MAX_ABS_VALUE) & np.isfinite(vals) & committed[:, None]
            for dim in np.unique(np.nonzero(huge)[1]):
                for e in np.unique(ep_of_row[huge[:, dim]]):
                    sel = huge[:, dim] & (ep_of_row == e)
                    v = vals[sel, dim]
                    rep.error(f"value {v[np.argmax(np.abs(v))]:g} beyond +-{MAX_ABS_VALUE:g} (validate.MAX_ABS_VALUE): "
                              "corrupt data; statistics over it would be meaningless", file=rel, episode=int(e),
                              frames=_ranges(fr_of_row[sel]), field=f"{key}[{dim}]")
            if key == ACTION:
                hand = vals[:, LATENT_DIM : LATENT_DIM + HAND_COMMAND_DIM]
                out = ((hand < 0) | (hand > 1)) & committed[:, None]
                for dim in range(HAND_COMMAND_DIM):
                    for e in np.unique(ep_of_row[out[:, dim]]):
                        sel = out[:, dim] & (ep_of_row == e)
                        v = hand[sel, dim]
                        rep.error(f"hand command outside [0, 1] (values {v.min():g}..{v.max():g})", file=rel,
                                  episode=int(e), frames=_ranges(fr_of_row[sel]),
                                  field=f"{ACTION}[{LATENT_DIM + dim}] ({['hand_left', 'hand_right'][dim]})")
        for ep in eps:
            e = int(ep["episode_index"])
            sel = np.flatnonzero(ep_of_row == e)
            n = int(ep["length"])
            rep.checked_frames += len(sel)
            if len(sel) != n:
                rep.error(f"the data file holds {len(sel)} frames, the episode table says {n}", file=rel, episode=e)
            if len(sel) == 0:
                continue
            order = sel[np.argsort(fr_of_row[sel], kind="stable")]
            fr = fr_of_row[order]
            if not np.array_equal(fr, np.arange(len(fr))):
                wrong = np.flatnonzero(fr != np.arange(len(fr)))
                rep.error(f"frame_index is not 0..{len(fr) - 1} in order", file=rel, episode=e,
                          frames=_ranges(fr[wrong]), field="frame_index")
            if not null["index"][order].any() and not np.array_equal(
                    idx[order], int(ep["dataset_from_index"]) + np.arange(len(order))):
                rep.error("index does not run from dataset_from_index by one", file=rel, episode=e, field="index")
            if not null["timestamp"][order].any():  # (null timestamps are reported above)
                _check_timestamps(ts[order], fr, meta.fps, rep, rel, e)
            bad_task = (task_idx[order] < 0) | (task_idx[order] >= max(len(meta.tasks), 1))
            if meta.tasks and bad_task.any():
                rep.error(f"task_index outside 0..{len(meta.tasks) - 1}", file=rel, episode=e,
                          frames=_ranges(fr[bad_task]), field="task_index")


def _check_timestamps(t: np.ndarray, fr: np.ndarray, fps: float, rep: ValidationReport, rel: str, e: int) -> None:
    """One episode's timestamps `t` (in frame order `fr`): from 0, increasing, one step 1/fps apart."""
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if len(back):
        rep.error("timestamps not increasing", file=rel, episode=e, frames=_ranges(fr[back + 1]), field="timestamp")
    gap = np.flatnonzero(np.abs(dt - 1.0 / fps) > TIMESTAMP_TOLERANCE_S)
    gap = np.setdiff1d(gap, back)
    if len(gap):
        j = gap[0]
        rep.error(f"timestamp step is not 1/fps = {1 / fps:.5f} s (first: {t[j]:.5f} -> {t[j + 1]:.5f} s)",
                  file=rel, episode=e, frames=_ranges(fr[gap + 1]), field="timestamp")
    if abs(t[0]) > TIMESTAMP_TOLERANCE_S:
        rep.error(f"first timestamp is {t[0]:.5f} s, expected 0", file=rel, episode=e, frames="0", field="timestamp")


INDEX_COLUMNS = ("episode_index", "frame_index", "timestamp", "index", "task_index")


def _scalar_column(table: pa.Table, key: str, rep: ValidationReport, rel: str) -> np.ndarray | None:
    """A frame-table index column as float64, NaN where a row is null; None (reported) when it does not
    hold numbers (a column declared with another numeric dtype is reported by `_check_column_type`)."""
    col = table.column(key).combine_chunks()
    if not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type)):
        try:
            col = pc.cast(col, pa.float64())
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
            rep.error(f"has type {col.type} whose values are not numbers", file=rel, field=key)
            return None
    return np.asarray(col.cast(pa.float64()).fill_null(np.nan).to_numpy(zero_copy_only=False), dtype=np.float64)


def _check_column_type(table: pa.Table, key: str, ft: dict | None, rep: ValidationReport, rel: str) -> None:
    """The stored value type of column `key` is the dtype info.json declares for it."""
    if ft is None or key not in table.column_names or ft.get("dtype") in ("video", "image", "string"):
        return
    try:
        want = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
    except TypeError:
        rep.error(f"info.json declares dtype {ft['dtype']!r}, not a numeric dtype", file=INFO_PATH, field=key)
        return
    typ = table.schema.field(key).type
    while pa.types.is_list(typ) or pa.types.is_large_list(typ) or pa.types.is_fixed_size_list(typ):
        typ = typ.value_type
    if typ != want:
        rep.error(f"stored as {typ}, but info.json declares {ft['dtype']} (readers would cast it silently)",
                  file=rel, field=key)


def _check_stats_json(meta: DatasetMeta, rep: ValidationReport) -> None:
    """meta/stats.json: an object {feature: {stat: list}} with finite values of the feature's size."""
    path = meta.root / STATS_PATH
    try:
        stats = read_json(path)
    except DatasetError as exc:
        rep.error(str(exc).removeprefix(f"{path}: "), file=STATS_PATH)
        return
    if not isinstance(stats, dict):
        rep.error(f"must be a JSON object of features, got a JSON {type(stats).__name__}", file=STATS_PATH)
        return
    for key, st in stats.items():
        ft = meta.features.get(key)
        if ft is None:
            rep.warn("statistics of a feature info.json does not declare", file=STATS_PATH, field=key)
            continue
        if not isinstance(st, dict):
            rep.error(f"must be an object of statistics, got {type(st).__name__}", file=STATS_PATH, field=key)
            continue
        media = ft.get("dtype") in ("video", "image")
        size = None if media else int(np.prod(ft["shape"]))
        for name in ("mean", "std", "min", "max"):
            if name not in st:
                rep.error(f"statistic {name!r} missing", file=STATS_PATH, field=key)
                continue
            try:
                v = np.asarray(st[name], dtype=np.float64)
            except (TypeError, ValueError):
                rep.error(f"statistic {name!r} is not a list of numbers", file=STATS_PATH, field=key)
                continue
            if v.dtype == object or not np.all(np.isfinite(v)):
                rep.error(f"statistic {name!r} holds NaN/inf or non-numbers", file=STATS_PATH, field=key)
            elif size is not None and v.size != size:
                rep.error(f"statistic {name!r} has {v.size} values, the feature has {size}", file=STATS_PATH,
                          field=key)
            elif name == "std" and (v < 0).any():
                rep.error("negative std", file=STATS_PATH, field=key)


def _decoded_timestamps(path: Path) -> np.ndarray:
    """Timestamps of the frames that actually decode (slower than reading packets)."""
    import av

    out = []
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        s.codec_context.thread_count = 1
        for frame in c.decode(s):
            out.append(frame.time)
    return np.array(out, dtype=np.float64)


def _decode_sample(path: Path, fps: float, groups: int) -> tuple[int, int, tuple[int, int, str] | None]:
    """Decode `groups` evenly spaced keyframe groups of a video (each from its keyframe to the
    frame before the next keyframe). Returns (groups decoded, groups in the file, failure),
    failure = (first frame, last frame, FFmpeg's message) of the group that does not decode."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        packets = sorted((p.pts, bool(p.is_keyframe)) for p in c.demux(s) if p.pts is not None)
        tb = s.time_base
    starts = [i for i, (_, key) in enumerate(packets) if key]
    pick = np.unique(np.linspace(0, len(starts) - 1, min(len(starts), groups)).round().astype(int)) if starts else []
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        s.codec_context.thread_count = 1
        for g in pick:
            first_pts = packets[starts[g]][0]
            last_pts = packets[(starts[g + 1] if g + 1 < len(starts) else len(packets)) - 1][0]
            try:
                c.seek(first_pts, stream=s, backward=True, any_frame=False)
                for frame in c.decode(s):
                    if frame.pts is not None and frame.pts >= last_pts:
                        break
            except av.error.FFmpegError as exc:
                lo, hi = (int(round(float(p * tb) * fps)) for p in (first_pts, last_pts))
                return len(pick), len(starts), (lo, hi, str(exc))
    return len(pick), len(starts), None


def _check_videos(meta: DatasetMeta, rep: ValidationReport, decode: bool = False,
                  sample_groups: int = SAMPLED_GROUPS) -> None:
    import av

    from omega0.data.video import frame_timestamps

    fps = meta.fps
    file_ts: dict[Path, np.ndarray | None] = {}
    broken: dict[Path, tuple[int, int, str]] = {}  # a sampled group that does not decode: file frames lo..hi
    groups = [0, 0]  # keyframe groups decoded, in all
    for key in meta.video_keys:
        ft = meta.features[key]
        h, w = int(ft["shape"][0]), int(ft["shape"][1])
        depth = meta.is_depth(key)
        for ep in meta.episodes:
            e = int(ep["episode_index"])
            try:
                path, from_ts = meta.episode_video(e, key)
            except DatasetError as exc:
                rep.error(str(exc), episode=e, field=key)
                continue
            rel = str(path.relative_to(meta.root))
            if path not in file_ts:
                if not path.exists():
                    rep.error("video file missing", file=rel, field=key)
                    file_ts[path] = None
                    continue
                try:
                    file_ts[path] = _decoded_timestamps(path) if decode else frame_timestamps(path)
                    with av.open(str(path)) as c:
                        s = c.streams.video[0]
                        fmt = s.codec_context.pix_fmt
                        if (s.codec_context.height, s.codec_context.width) != (h, w):
                            rep.error(f"frames are {s.codec_context.width}x{s.codec_context.height}, info.json says "
                                      f"{w}x{h}", file=rel, field=key)
                        if depth and fmt not in ("gray16le", "gray16be"):
                            rep.error(f"depth video has pixel format {fmt}, expected gray16le (lossless uint16)",
                                      file=rel, field=key)
                    if not decode and sample_groups > 0:
                        done, total, failure = _decode_sample(path, fps, sample_groups)
                        groups[0] += done
                        groups[1] += total
                        if failure is not None:
                            broken[path] = failure
                            lo, hi, msg = failure
                            if not any(_overlaps(meta, ep, key, path, lo, hi) for ep in meta.episodes):
                                rep.error(f"frames {lo}-{hi} of the file do not decode ({msg})", file=rel, field=key)
                except (av.error.FFmpegError, OSError, ValueError) as exc:
                    rep.error(f"unreadable video ({exc})", file=rel, field=key)
                    file_ts[path] = None
            ts = file_ts[path]
            if ts is None:
                continue
            if path in broken and _overlaps(meta, ep, key, path, *broken[path][:2]):
                lo, hi, msg = broken[path]
                first = int(round(from_ts * fps))
                lo, hi = max(lo - first, 0), min(hi - first, int(ep["length"]) - 1)
                rep.error(f"the video does not decode ({msg})", file=rel, episode=e,
                          frames=str(lo) if lo == hi else f"{lo}-{hi}", field=key)
            n = int(ep["length"])
            expected = np.round((from_ts + np.arange(n) / fps) * fps).astype(np.int64)
            present = np.round(ts * fps).astype(np.int64)
            have = np.isin(expected, present)
            if not have.all():
                rep.error(f"{int((~have).sum())} of {n} frames missing from the video", file=rel, episode=e,
                          frames=_ranges(np.flatnonzero(~have)), field=key)
    if decode:
        rep.video_check = "every frame decoded"
    elif sample_groups > 0 and meta.video_keys:
        rep.video_check = (f"{groups[0]} of {groups[1]} keyframe groups decoded (up to {sample_groups} per file, "
                           "evenly spaced; `--decode` decodes every frame)")


def _overlaps(meta: DatasetMeta, ep: dict, key: str, path: Path, lo: int, hi: int) -> bool:
    """Whether episode `ep`'s frames of view `key` overlap frames lo..hi of video file `path`."""
    try:
        ep_path, from_ts = meta.episode_video(int(ep["episode_index"]), key)
    except DatasetError:
        return False
    if ep_path != path:
        return False
    first = int(round(from_ts * meta.fps))
    return first <= hi and lo < first + int(ep["length"])
