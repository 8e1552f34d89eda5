"""Frozen-feature caches: the features of the frozen encoders, computed once per dataset.

    DATASET/cache/<encoder>-<key>/
        index.json                 encoder, fingerprint, key, views, feature shapes/dtypes,
                                   the dataset's frame and episode counts, shard row ranges
        shard-00000.safetensors    rows [0, R), shard-00001 rows [R, 2R), ...

`<key>` is a hash of the encoder's fingerprint (its config and weights, from the policy's
`encoder_fingerprints()` or `ActionVLM.fingerprint()`) and of what else shapes the features
(the future window; for wan, the mode), so a changed encoder looks for a different directory.
What is cached:

    vjepa  per (frame, view)     "features.image"  (N, D)    the current-image tokens
    wan    per (frame, view)     "features.future" (16, T', h, w), "features.future_mask" (T',)
    vlm    per (frame, view)     "features.vlm"    (N_vlm, D_vlm)
    t5     per instruction       "features.text"   (L, D), "features.text_mask" (L,)

Rows of per-frame caches are ordered frame-major: row = frame * len(views) + view position.

The wan cache has two modes (`omega0 cache build --encoder wan --wan-mode stream|reference`):
`stream` (the default, and what training reads) encodes each episode once through the causal
VAE and gives every row its K/4 targets from that one pass; `reference` encodes each row's
own window [o_t .. o_t+K] as `WanVideoEncoder.encode_future` does, ~K+1 frame encodings per
row. The targets cover the same frames with the same masks; the streamed ones also see up
to `stream_context()` frames before o_t (omega0.models.image_encoders explains the
difference). Their keys differ, so neither is ever read as the other.
A cache is built in `DIR/cache/.tmp-<name>-<pid>` and renamed into place when complete, so
a killed build never leaves a cache that looks valid. Reading memory-maps the shards
(safetensors `safe_open`), one row at a time.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save_file
from tqdm import tqdm

from omega0.data import DatasetMeta, OmegaDataset
from omega0.data.keys import VIEW_NAMES
from omega0.fileio import replace_dir

log = logging.getLogger(__name__)

ENCODERS = ("vjepa", "t5", "wan", "vlm")
FRAME_ENCODERS = ("vjepa", "wan", "vlm")
FEATURE_KEYS = {
    "vjepa": ("features.image",),
    "wan": ("features.future", "features.future_mask"),
    "vlm": ("features.vlm",),
    "t5": ("features.text", "features.text_mask"),
}
CACHE_VERSION = 1
VIEW_INDEX = {"ego": 0, "exo": 1, "exo_depth": 2}
WAN_MODES = ("stream", "reference")


class CacheError(RuntimeError):
    """A missing or stale cache; the message says which command builds it."""


def cache_key(encoder: str, fingerprint: str, future_frames: int, wan_mode: str = "stream") -> str:
    """The directory key: encoder fingerprint + the settings that shape the cached rows.

    The views are not part of the key: a cache holds the views it was built for (all of the
    dataset's by default) and a reader asking for another view gets an error saying so. The
    reference wan key is the one caches had before the streamed mode existed.
    """
    if wan_mode not in WAN_MODES:
        raise ValueError(f"unknown wan_mode {wan_mode!r}; known: {WAN_MODES}")
    desc = {"v": CACHE_VERSION, "encoder": encoder, "fingerprint": fingerprint}
    if encoder == "wan":
        desc["future_frames"] = int(future_frames)
        if wan_mode == "stream":
            desc["wan_mode"] = "stream"
    return hashlib.sha256(json.dumps(desc, sort_keys=True).encode()).hexdigest()[:16]


def cache_dir(dataset: str | Path, encoder: str, key: str) -> Path:
    return Path(dataset) / "cache" / f"{encoder}-{key}"


def view_index(view_key: str) -> int:
    return VIEW_INDEX[VIEW_NAMES[view_key]]


# --------------------------------------------------------------------------- build


@dataclass(frozen=True)
class CacheSpec:
    """What to build: `encode(batch) -> {feature key: (B, ...) tensor}` over dataset items, or
    (wan_mode="stream") `encode_episode(frames (T, ...)) -> {feature key: (T, ...) tensor}`
    over whole episodes of one view."""

    encoder: str
    fingerprint: str
    views: tuple[str, ...]
    future_frames: int
    encode: Callable[[dict], dict[str, torch.Tensor]]
    wan_mode: str = "stream"
    encode_episode: Callable[[torch.Tensor], dict[str, torch.Tensor]] | None = None

    def __post_init__(self) -> None:
        if self.wan_mode not in WAN_MODES:
            raise ValueError(f"unknown wan_mode {self.wan_mode!r}; known: {WAN_MODES}")
        if self.streamed and self.encode_episode is None:
            raise ValueError("a streamed wan CacheSpec needs encode_episode")

    @property
    def streamed(self) -> bool:
        return self.encoder == "wan" and self.wan_mode == "stream"


def build_cache(
    dataset_root: str | Path,
    spec: CacheSpec,
    *,
    horizon: int = 1,
    batch_size: int = 16,
    shard_rows: int = 4096,
    num_workers: int = 0,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Compute `spec`'s features for every frame x view (or instruction) of the dataset."""
    if spec.encoder not in ENCODERS:
        raise ValueError(f"unknown encoder {spec.encoder!r}; known: {ENCODERS}")
    for name, v in (("batch_size", batch_size), ("shard_rows", shard_rows), ("horizon", horizon)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:  # -1 built an empty cache that later runs reused
            raise ValueError(f"build_cache: {name} must be an integer >= 1, got {v!r}")
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 0:
        raise ValueError(f"build_cache: num_workers must be an integer >= 0, got {num_workers!r}")
    root = Path(dataset_root)
    meta = DatasetMeta.load(root)
    key = cache_key(spec.encoder, spec.fingerprint, spec.future_frames, spec.wan_mode)
    final = cache_dir(root, spec.encoder, key)
    if final.is_dir() and (final / "index.json").is_file() and not overwrite:
        log.info("cache %s exists; nothing to do", final)
        return final
    tmp = _fresh_tmp_dir(root, final)
    if spec.encoder == "t5":
        shards, info_keys, extra = _build_text(meta, spec, tmp, batch_size, progress)
    elif spec.streamed:
        shards, info_keys = _build_streamed(root, meta, spec, tmp, shard_rows, progress)
        extra = {"wan_mode": "stream"}
    else:
        shards, info_keys = _build_per_frame(root, meta, spec, tmp, horizon, batch_size, shard_rows, progress)
        extra = {"wan_mode": "reference"} if spec.encoder == "wan" else {}
    _write_index(tmp, _index_info(spec, key, meta, info_keys, shards, extra))
    _move_into_place(root, tmp, final)
    log.info("wrote cache %s (%s rows)", final, shards[-1]["stop"] if shards else 0)
    return final


def _fresh_tmp_dir(root: Path, final: Path) -> Path:
    """An empty `DIR/cache/.tmp-<name>-<pid>` to build `final` in."""
    (root / "cache").mkdir(exist_ok=True)
    tmp = root / "cache" / f".tmp-{final.name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    return tmp


def _feature_info(tensors: dict[str, torch.Tensor]) -> dict[str, dict]:
    """{feature key: per-row shape and dtype} of a shard's tensors (index.json "features")."""
    return {k: {"shape": list(v.shape[1:]), "dtype": str(v.dtype)} for k, v in tensors.items()}


def _write_shard(tmp: Path, shards: list[dict], buf: dict[str, list[torch.Tensor]], rows: int) -> dict[str, dict]:
    """Write the buffered `rows` rows as the next shard, append its row range to `shards`;
    return its features' shapes and dtypes."""
    start = shards[-1]["stop"] if shards else 0
    name = f"shard-{len(shards):05d}.safetensors"
    tensors = {k: torch.cat(v).contiguous() for k, v in buf.items()}
    save_file(tensors, str(tmp / name))
    shards.append({"file": name, "start": start, "stop": start + rows})
    return _feature_info(tensors)


def _build_text(meta, spec: CacheSpec, tmp: Path, batch_size: int,
                progress: bool) -> tuple[list[dict], dict, dict]:
    """The t5 cache: one row per instruction (the episodes' and the dataset's tasks, sorted), one shard."""
    tasks = sorted({str(e["task"]) for e in meta.episodes} | set(meta.tasks or []))
    rows = {k: [] for k in FEATURE_KEYS["t5"]}
    for i in tqdm(range(0, len(tasks), batch_size), desc="cache t5", disable=not progress):
        out = spec.encode({"task": tasks[i: i + batch_size]})
        for k in rows:
            rows[k].append(out[k].detach().cpu())
    tensors = _pad_cat(rows)
    save_file(tensors, str(tmp / "shard-00000.safetensors"))
    shards = [{"file": "shard-00000.safetensors", "start": 0, "stop": len(tasks)}]
    return shards, _feature_info(tensors), {"tasks": tasks}


def _build_per_frame(root: Path, meta, spec: CacheSpec, tmp: Path, horizon: int, batch_size: int,
                     shard_rows: int, progress: bool) -> tuple[list[dict], dict]:
    """A per-(frame, view) cache from dataset items (vjepa, vlm, reference wan), rows frame-major."""

    need_future = spec.encoder == "wan"
    bases = [OmegaDataset(root, horizon=horizon, future_frames=spec.future_frames if need_future else 0,
                          views=(v,), load_future=need_future) for v in spec.views]
    V, F = len(spec.views), meta.num_frames
    shards, info_keys = [], {}
    buf: dict[str, list[torch.Tensor]] = {}
    buffered = 0
    bar = tqdm(total=F * V, desc=f"cache {spec.encoder}", unit="row", disable=not progress)
    for f0 in range(0, F, batch_size):
        frames = list(range(f0, min(F, f0 + batch_size)))
        per_view = [_encode_frames(spec, bases[v_i], frames, view) for v_i, view in enumerate(spec.views)]
        for k in FEATURE_KEYS[spec.encoder]:
            stacked = torch.stack([pv[k] for pv in per_view], dim=1)  # (B, V, ...)
            buf.setdefault(k, []).append(stacked.reshape(-1, *stacked.shape[2:]))  # (B*V, ...) frame-major
        buffered += len(frames) * V
        bar.update(len(frames) * V)
        if buffered >= shard_rows or f0 + batch_size >= F:
            shard_info = _write_shard(tmp, shards, buf, buffered)
            info_keys = info_keys or shard_info
            buf, buffered = {}, 0
    bar.close()
    return shards, info_keys


def _encode_frames(spec: CacheSpec, base, frames: list[int], view: str) -> dict[str, torch.Tensor]:
    """`spec.encode` of one view's dataset items at `frames`, {feature key: (B, ...) on the CPU}."""
    batch = torch.utils.data.default_collate([base[f] for f in frames])
    batch["view"] = torch.full((len(frames),), view_index(view), dtype=torch.long)
    batch["view_key"] = view
    out = spec.encode(batch)
    return {k: out[k].detach().cpu() for k in FEATURE_KEYS[spec.encoder]}


def _index_info(spec: CacheSpec, key: str, meta, info_keys: dict, shards: list[dict], extra: dict) -> dict:
    """index.json: what was cached, for which dataset, in which shards."""
    return {
        "version": CACHE_VERSION, "encoder": spec.encoder, "fingerprint": spec.fingerprint, "key": key,
        "views": list(spec.views), "future_frames": spec.future_frames, "features": info_keys,
        "num_frames": meta.num_frames, "num_episodes": meta.num_episodes,
        "episode_lengths": [int(e["length"]) for e in meta.episodes], "shards": shards, **extra,
    }


def _write_index(tmp: Path, info: dict) -> None:
    with open(tmp / "index.json", "w") as f:
        json.dump(info, f, indent=1)
        f.flush()
        os.fsync(f.fileno())


def _move_into_place(root: Path, tmp: Path, final: Path) -> None:
    """Rename the complete build `tmp` to `final`, replacing an old cache there."""
    replace_dir(tmp, final, root / "cache" / f".tmp-old-{final.name}-{os.getpid()}")


def _build_streamed(root: Path, meta, spec: CacheSpec, tmp: Path, shard_rows: int,
                    progress: bool) -> tuple[list[dict], dict]:
    """The streamed wan cache: each episode x view decoded and encoded once, rows frame-major."""

    ds = OmegaDataset(root, horizon=1, future_frames=0, views=tuple(spec.views), load_future=False)
    keys = FEATURE_KEYS["wan"]
    V = len(spec.views)
    shards, info_keys, buf, buffered, expect = [], {}, {k: [] for k in keys}, 0, 0
    bar = tqdm(total=meta.num_frames * V, desc="cache wan (stream)", unit="row", disable=not progress)
    order = sorted(range(meta.num_episodes), key=lambda e: int(meta.episodes[e]["dataset_from_index"]))
    for n, e in enumerate(order):
        ep = meta.episodes[e]
        if int(ep["dataset_from_index"]) != expect:
            raise ValueError(f"{root}: episode {e} starts at frame {ep['dataset_from_index']}, expected {expect} "
                             "(the episodes must tile the frame table)")
        expect = int(ep["dataset_to_index"])
        frames = ds.read_episode(e, list(spec.views))
        per_view = [spec.encode_episode(torch.from_numpy(frames[v])) for v in spec.views]
        for k in keys:
            stacked = torch.stack([pv[k].detach().cpu() for pv in per_view], dim=1)  # (T, V, ...)
            buf[k].append(stacked.reshape(-1, *stacked.shape[2:]))  # (T*V, ...) frame-major
        rows = (expect - int(ep["dataset_from_index"])) * V
        buffered += rows
        bar.update(rows)
        if buffered >= shard_rows or n == len(order) - 1:
            shard_info = _write_shard(tmp, shards, buf, buffered)
            info_keys = info_keys or shard_info
            buf, buffered = {k: [] for k in keys}, 0
    bar.close()
    if expect != meta.num_frames:
        raise ValueError(f"{root}: the episodes cover {expect} of {meta.num_frames} frames")
    return shards, info_keys


def _pad_cat(rows: dict[str, list[torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Concatenate per-batch (B, L, ...) text features, padding L to the longest (mask False)."""
    L = max(t.shape[1] for t in rows["features.text"])
    out = {}
    for k, parts in rows.items():
        padded = []
        for t in parts:
            if t.shape[1] < L:
                pad = torch.zeros(t.shape[0], L - t.shape[1], *t.shape[2:], dtype=t.dtype)
                t = torch.cat([t, pad], 1)
            padded.append(t)
        out[k] = torch.cat(padded).contiguous()
    return out


# --------------------------------------------------------------------------- read


class FeatureCache:
    """Reads one built cache. `row(frame, view)` / `text(task)` -> {feature key: tensor}."""

    def __init__(self, dataset_root: str | Path, encoder: str, fingerprint: str, future_frames: int,
                 command_suffix: str = "", wan_mode: str = "stream") -> None:
        self.root = Path(dataset_root)
        self.encoder = encoder
        key = cache_key(encoder, fingerprint, future_frames, wan_mode)
        self.dir = cache_dir(self.root, encoder, key)
        self.command = cmd = f"omega0 cache build --dataset {self.root} --encoder {encoder}{command_suffix}"
        if not (self.dir / "index.json").is_file():
            caches = self.root / "cache"
            others = sorted(p.name for p in caches.glob(f"{encoder}-*")) if caches.is_dir() else []
            why = (f"the caches present ({', '.join(others)}) were built for a different encoder, weights or "
                   f"settings (stale)") if others else "no cache was built"
            raise CacheError(f"{self.root}: missing '{encoder}' feature cache {self.dir.name} — {why}. "
                             f"Build it with:\n    {cmd}")
        with open(self.dir / "index.json") as f:
            self.info = json.load(f)
        meta = DatasetMeta.load(self.root)
        lengths = [int(e["length"]) for e in meta.episodes]
        if self.info.get("num_frames") != meta.num_frames or self.info.get("episode_lengths") != lengths:
            raise CacheError(f"{self.dir}: stale cache — built for {self.info.get('num_frames')} frames / "
                             f"{self.info.get('num_episodes')} episodes, the dataset now has {meta.num_frames} / "
                             f"{meta.num_episodes}. Rebuild it with:\n    {cmd} --overwrite")
        self.views = tuple(self.info["views"])
        self.keys = tuple(self.info["features"])
        self._starts = np.array([s["start"] for s in self.info["shards"]], dtype=np.int64)
        self._handles: dict[int, object] = {}
        if encoder == "t5":
            self._task_row = {t: i for i, t in enumerate(self.info["tasks"])}

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_handles"] = {}  # file handles never cross a process boundary (DataLoader workers)
        return state

    def _handle(self, shard: int):
        h = self._handles.get(shard)
        if h is None:
            h = safe_open(str(self.dir / self.info["shards"][shard]["file"]), framework="pt")
            self._handles[shard] = h
        return h

    def _row(self, r: int) -> dict[str, torch.Tensor]:
        s = int(np.searchsorted(self._starts, r, side="right") - 1)
        local = r - int(self._starts[s])
        h = self._handle(s)
        return {k: h.get_slice(k)[local: local + 1][0] for k in self.keys}

    def row(self, frame: int, view: str) -> dict[str, torch.Tensor]:
        try:
            v = self.views.index(view)
        except ValueError:
            raise CacheError(f"{self.dir}: view {view!r} not cached (cached: {list(self.views)}). Rebuild with:\n    "
                             f"{self.command} --overwrite") from None
        return self._row(int(frame) * len(self.views) + v)

    def text(self, task: str) -> dict[str, torch.Tensor]:
        r = self._task_row.get(task)
        if r is None:
            raise CacheError(f"{self.dir}: instruction {task!r} is not in the text cache; rebuild it with:\n    "
                             f"{self.command} --overwrite")
        return self._row(r)


# --------------------------------------------------------------------------- the policy's encoders

# policy.encoder_fingerprints() names of the cache encoders
FINGERPRINT_NAME = {"vjepa": "image", "t5": "text", "wan": "future", "vlm": "vlm"}


def policy_cache_spec(policy, encoder: str, views: tuple[str, ...], wan_mode: str = "stream") -> CacheSpec:
    """A CacheSpec computing `encoder`'s features with the policy's own frozen encoders.

    `vjepa` is the current-image encoder whichever it is (V-JEPA, or Wan in the
    image_encoder="wan" ablation); its fingerprint says which. `wan_mode` picks the streamed
    or the per-row (reference) future targets; other encoders ignore it.
    """
    if encoder not in ENCODERS:
        raise ValueError(f"unknown encoder {encoder!r}; known: {ENCODERS}")
    fps = policy.encoder_fingerprints()
    name = FINGERPRINT_NAME[encoder]
    if name not in fps:
        raise ValueError(f"this policy has no '{encoder}' encoder to cache (it uses: "
                         f"{', '.join(k for k, v in FINGERPRINT_NAME.items() if v in fps)})")
    enc = policy.encoders
    dev = policy.device

    def encode(batch: dict) -> dict[str, torch.Tensor]:
        if encoder == "t5":
            f, m = enc.text(list(batch["task"]))
            return {"features.text": f, "features.text_mask": m}
        key = batch["view_key"]
        img = batch[key].to(dev)
        if encoder == "vjepa":
            return {"features.image": enc.image(img)}
        if encoder == "wan":
            z, m = enc.future(img, batch[f"future.{key}"].to(dev), batch["future_is_pad"].to(dev))
            return {"features.future": z, "features.future_mask": m}
        # One call per instruction: a VLM whose text padding is unmasked (the stand-in's) would
        # otherwise give a row features that depend on the other rows' instructions.
        tasks = list(batch["task"])
        out = None
        for task in dict.fromkeys(tasks):
            idx = [i for i, t in enumerate(tasks) if t == task]
            f = enc.vlm(batch["view"][idx].to(dev), img[idx], [task] * len(idx))
            out = f.new_zeros(len(tasks), *f.shape[1:]) if out is None else out
            out[idx] = f
        return {"features.vlm": out}

    K = int(policy.config.future_frames)

    def encode_episode(frames: torch.Tensor) -> dict[str, torch.Tensor]:
        z, m = enc.wan.encode_episode(frames.to(dev), K)
        return {"features.future": z, "features.future_mask": m}

    streamed = encoder == "wan" and wan_mode == "stream"
    return CacheSpec(encoder=encoder, fingerprint=fps[name], views=tuple(views), future_frames=K, encode=encode,
                     wan_mode=wan_mode if encoder == "wan" else "stream",
                     encode_episode=encode_episode if streamed else None)

