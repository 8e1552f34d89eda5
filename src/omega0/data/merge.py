"""Merging ω-HOME datasets into a new one (`omega0 data merge`)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from tqdm import tqdm

from omega0.data.dataset import OmegaDataset
from omega0.data.format import DatasetMeta, read_episode_stats
from omega0.data.keys import ACTION, SMPL, STATE
from omega0.data.stats import IMAGE_STAT_NAMES
from omega0.data.video import extract_video
from omega0.data.writer import DatasetWriter, video_config_from_info


def merge_datasets(out: str | os.PathLike, inputs, progress: bool = True) -> int:
    """Append every episode of `inputs` (in order) to a new dataset at `out`; returns the episode count.

    The inputs must agree on embodiment, fps, views and image size; episodes keep their task
    strings and stage marks. Videos encoded as the first input's are copied packet by packet (no
    re-encoding, the slow part: the merged frames are the inputs' exactly) with their episodes'
    stored image statistics, so that none is decoded; others are decoded and encoded again.
    """
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"merge: output {out} already exists")
    inputs = [Path(p) for p in inputs]
    metas = _check_inputs(inputs)
    first = metas[0]
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.merge.", dir=out.parent if out.parent.exists() else None))
    root = tmp / "dataset"
    n = 0
    try:
        writer = DatasetWriter.create(
            root, embodiment=first.embodiment.name, fps=first.fps, views=tuple(first.views),
            image_size=tuple(first.image_size or (96, 96)), has_smpl=bool(first.has_smpl),
            robot_type=first.info.get("robot_type"), video_config=video_config_from_info(first.info),
        )
        with writer:
            bar = tqdm(total=sum(m.num_episodes for m in metas), desc="merge", disable=not progress)
            for p, m in zip(inputs, metas, strict=True):
                n += _append_dataset(writer, p, m, first, tmp, bar)
            bar.close()
        out.parent.mkdir(parents=True, exist_ok=True)
        os.replace(root, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return n


def _check_inputs(inputs: list[Path]) -> list[DatasetMeta]:
    """The inputs' metadata, once they exist and agree on embodiment, fps, views, image size and SMPL."""
    if not inputs:
        raise ValueError("merge: no input datasets")
    metas = []
    for p in inputs:
        if not p.exists():
            raise FileNotFoundError(f"merge: input dataset {p} does not exist")
        metas.append(DatasetMeta.load(p))
    first = metas[0]

    def sig(m):
        return (m.embodiment.name, m.fps, tuple(m.views), tuple(m.image_size or ()), bool(m.has_smpl))

    for p, m in zip(inputs, metas, strict=True):
        if sig(m) != sig(first):
            raise ValueError(f"merge: {p} has (embodiment, fps, views, image size, smpl) {sig(m)}, {inputs[0]} has "
                             f"{sig(first)}")
    return metas


def _append_dataset(writer: DatasetWriter, p: Path, m: DatasetMeta, first: DatasetMeta, tmp: Path, bar) -> int:
    """Every episode of the dataset at `p` appended to `writer`; how many."""
    has_smpl = bool(first.has_smpl)
    ds = OmegaDataset(p, views=tuple(m.views), load_future=False)
    copy = _same_encoding(m, first)  # copy the videos' packets, or decode and encode
    stats = read_episode_stats(p, m.views) if copy else None
    stored = copy and all(set(e[k]) == set(IMAGE_STAT_NAMES) for e in stats for k in m.views)
    for idx in range(m.num_episodes):  # frames are read only to compute stats not stored
        keys = ([] if stored else [*m.views]) + [STATE, ACTION] + ([SMPL] if has_smpl else [])
        arrays = ds.read_episode(idx, keys=keys + ["task", "stages"])
        rec = {k: arrays[k] for k in keys}
        rec["task"] = arrays["task"]
        if arrays.get("stages") is not None:
            rec["stages"] = arrays["stages"]
        writer.add_episode(rec, encoded=_cut_videos(m, idx, tmp, first.fps) if copy else None,
                           image_stats=stats[idx] if stored else None)
        bar.update(1)
    return m.num_episodes


def _same_encoding(meta: DatasetMeta, first: DatasetMeta) -> bool:
    """Whether `meta`'s videos are encoded as the merged dataset encodes them (its first input's
    settings), so that their packets can be copied as they are."""
    feats = lambda m: [m.info["features"][k].get("info") for k in m.views]  # noqa: E731
    return meta.info.get("video_encoding") == first.info.get("video_encoding") and feats(meta) == feats(first)


def _cut_videos(meta: DatasetMeta, episode: int, tmp: Path, fps: int) -> dict[str, Path]:
    """Each view of one episode cut out of its shared file into a file of its own (no re-encoding)."""
    length = int(meta.episodes[episode]["length"])
    out = {}
    for key in meta.views:
        src, from_ts = meta.episode_video(episode, key)
        out[key] = tmp / f"cut.{key}.mp4"
        extract_video(src, out[key], from_ts, length, fps)
    return out
