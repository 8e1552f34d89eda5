"""What DatasetWriter checks before it writes: a new dataset's layout (views, image size, fps), and each episode's
every key, shape, dtype and value range against the dataset it is added to, so that a bad episode is refused
whole and leaves the dataset as it was."""

from __future__ import annotations

import numpy as np

from omega0.data.keys import ACTION, DEPTH_EXO, SMPL, SMPL_DIM, STATE, TASK, VIEW_KEYS
from omega0.data.stats import IMAGE_STAT_NAMES
from omega0.data.video import count_frames
from omega0.embodiment import HAND_COMMAND_DIM, LATENT_DIM


def check_layout(views: tuple[str, ...], image_size, fps: int) -> tuple[int, int]:
    """The image (height, width) of a new dataset, once its views, image size and fps are checked."""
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
    return h, w


def check_episode(ep: dict, encoded: dict, image_stats: dict, *, index: int, embodiment, features: dict,
                  views: tuple[str, ...]) -> int:
    """The frame count of episode `index`, once every part of it is checked against the dataset it is added to
    (its embodiment, features and views); ValueError (TypeError for a non-dict) if a part does not fit."""
    if not isinstance(ep, dict):
        raise TypeError(f"an episode is a dict of arrays, got {type(ep).__name__}")
    where = f"episode {index}"
    for key, st in image_stats.items():
        if key not in encoded:
            raise ValueError(f"{where}: image_stats for {key!r}, which is not an encoded view of this episode")
        if not isinstance(st, dict) or set(st) != set(IMAGE_STAT_NAMES):
            raise ValueError(f"{where}: image_stats[{key!r}] must hold {list(IMAGE_STAT_NAMES)}, got "
                             f"{sorted(st) if isinstance(st, dict) else type(st).__name__}")
    for key in (STATE, ACTION) + tuple(views):
        if key not in ep and key not in image_stats:
            raise ValueError(f"{where}: missing {key!r}")
    task = ep.get(TASK)
    if not isinstance(task, str) or not task.strip():
        raise ValueError(f"{where}: 'task' must be a non-empty string, got {task!r}")
    T = len(ep[STATE])
    if T == 0:
        raise ValueError(f"{where}: no frames")
    _check_arrays(ep, T, where, embodiment, features)
    _check_images(ep, encoded, T, where, features, views)
    _check_stages(ep.get("stages"), where)
    return T


def _check_arrays(ep: dict, T: int, where: str, embodiment, features: dict) -> None:
    """State, action (hand commands in [0, 1]) and SMPL, if the dataset has it: shape, float, finite."""
    specs = {STATE: (embodiment.state_dim,), ACTION: (embodiment.action_dim,)}
    if SMPL in features:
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
        raise ValueError(f"{where}: hand command {['left', 'right'][d]} = {hand[t, d]:g} at frame {t} is outside "
                         "[0, 1]")


def _check_images(ep: dict, encoded: dict, T: int, where: str, features: dict, views: tuple[str, ...]) -> None:
    """Encoded videos have T frames; raw views are uint8 (T, H, W, 3), depth uint16 (T, H, W)."""
    h, w = features[views[0]]["shape"][:2] if views else (0, 0)
    for key, path in encoded.items():
        if key not in views:
            raise ValueError(f"{where}: encoded video for {key!r}, which is not a view of this dataset")
        n = count_frames(path)
        if n != T:
            raise ValueError(f"{where}: the encoded {key!r} video {path} has {n} frames, the episode {T}")
    for key in views:
        if key not in ep:  # encoded, its stats given
            continue
        a = np.asarray(ep[key])
        want = (T, h, w) if key == DEPTH_EXO else (T, h, w, 3)
        dtype = np.uint16 if key == DEPTH_EXO else np.uint8
        if a.shape != want or a.dtype != dtype:
            raise ValueError(f"{where}: {key!r} must be {np.dtype(dtype).name} {want}, got {a.dtype} {a.shape}")


def _check_stages(stages, where: str) -> None:
    """An episode's optional stage marks: {"names": [...], "completed": [0/1 per name]}."""
    if stages is None:
        return
    if not isinstance(stages, dict) or set(stages) - {"names", "completed"} or "names" not in stages:
        raise ValueError(f"{where}: 'stages' must be {{'names': [...], 'completed': [0/1, ...]}}, got {stages!r}")
    names, done = list(stages["names"]), list(stages.get("completed", [0] * len(stages["names"])))
    if len(names) != len(done) or any(int(x) not in (0, 1) for x in done):
        raise ValueError(f"{where}: stage marks must be one 0/1 per stage name, got {stages!r}")
