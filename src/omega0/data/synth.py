"""Synthetic ω-HOME episodes with every modality, for tests, demos and benchmarks.

Nothing here is physically meaningful; it is shaped like the real thing:
- state: smooth joint trajectories (sums of random low-frequency sinusoids), hand joints that
  follow the hand commands, and the 6-D torso rotation of a smoothly turning pelvis
- action: a smooth 64-D latent and two hand commands in [0, 1]
- SMPL: smooth axis-angle joint rotations and a walking root translation
- images: a room-coloured background with a disc and a square whose motion follows the
  trajectory (ego and exo see different layouts); depth (mm) of a tilted floor plane with
  the same objects closer to the camera
- a household task instruction, and stage marks drawn per episode
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, SMPL, SMPL_DIM, STATE, VIEW_KEYS
from omega0.data.rotations import axis_angle_to_quat, matrix_to_rot6d, quat_multiply, quat_to_matrix, yaw_to_quat
from omega0.data.writer import DatasetWriter
from omega0.embodiment import HAND_COMMAND_DIM, LATENT_DIM, Embodiment, get_embodiment

log = logging.getLogger(__name__)

TASKS: list[tuple[str, list[str]]] = [
    ("pick the apple and place it into the basket", ["reach apple", "grasp apple", "place in basket"]),
    ("open the fridge door", ["walk to fridge", "grasp handle", "open door"]),
    ("wipe the table with the cloth", ["pick cloth", "wipe table"]),
    ("push the chair under the table", ["walk to chair", "push chair"]),
]


def _smooth(rng: np.random.Generator, T: int, dim: int, fps: float, scale: float = 1.0,
            max_hz: float = 0.8) -> np.ndarray:
    """(T, dim) sums of 3 random sinusoids per dimension, amplitude ~scale."""
    t = np.arange(T)[:, None] / fps  # (T, 1)
    out = np.zeros((T, dim))
    for _ in range(3):
        freq = rng.uniform(0.05, max_hz, dim)
        phase = rng.uniform(0, 2 * np.pi, dim)
        amp = rng.uniform(0.2, 1.0, dim) * scale / 3
        out += amp * np.sin(2 * np.pi * freq * t + phase)
    return out


def _render(traj: np.ndarray, size: tuple[int, int], palette: np.ndarray,
            seed_shift: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB (T, H, W, 3) uint8 frames and masks of two moving shapes from a (T, 4) trajectory in [-1, 1]."""
    T = len(traj)
    H, W = size
    yy, xx = np.mgrid[0:H, 0:W]
    yy = yy[None] / H  # (1, H, W)
    xx = xx[None] / W
    cx = (0.5 + 0.3 * traj[:, 0])[:, None, None]  # (T, 1, 1)
    cy = (0.5 + 0.3 * traj[:, 1])[:, None, None]
    sx = (0.5 + 0.3 * np.sin(traj[:, 2] + seed_shift))[:, None, None]
    sy = (0.5 + 0.3 * np.cos(traj[:, 3] + seed_shift))[:, None, None]
    disc = (xx - cx) ** 2 + (yy - cy) ** 2 < 0.12**2  # (T, H, W)
    square = (np.abs(xx - sx) < 0.1) & (np.abs(yy - sy) < 0.1)
    img = np.empty((T, H, W, 3), dtype=np.float64)
    shade = 0.75 + 0.25 * yy[..., None]  # floor gradient, (1, H, W, 1)
    img[:] = palette[0] * shade
    img[square] = palette[1]
    img[disc] = palette[2]
    return np.clip(img, 0, 255).astype(np.uint8), disc, square


def synth_episode(
    rng: np.random.Generator,
    embodiment: str | Embodiment = "g1_dex3",
    frames: int = 60,
    image_size: tuple[int, int] = (96, 96),
    views: tuple[str, ...] = VIEW_KEYS,
    has_smpl: bool = True,
    fps: int = 30,
    task_id: int | None = None,
) -> dict:
    """One synthetic episode as `DatasetWriter.add_episode` takes it."""
    emb = embodiment if isinstance(embodiment, Embodiment) else get_embodiment(embodiment)
    T = int(frames)
    if T < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    task_id = int(rng.integers(len(TASKS))) if task_id is None else task_id % len(TASKS)
    task, stage_names = TASKS[task_id]

    action, state, traj, yaw = _motion(rng, emb, T, fps)
    ep: dict = {STATE: state.astype(np.float32), ACTION: action.astype(np.float32), "task": task}
    if has_smpl:
        pose = _smooth(rng, T, 72, fps, scale=0.3)
        pose[:, :3] = np.stack([np.zeros(T), np.zeros(T), yaw], 1)  # root: upright, turning
        trans = np.cumsum(_smooth(rng, T, 3, fps, scale=0.01), axis=0) + [0.0, 0.0, 0.9]
        ep[SMPL] = np.concatenate([pose, trans], axis=1).astype(np.float32)
        assert ep[SMPL].shape[1] == SMPL_DIM
    ep.update(_views(rng, traj, views, image_size, fps))
    done = np.zeros(len(stage_names), dtype=int)
    n_done = int(rng.integers(0, len(stage_names) + 1))
    done[:n_done] = 1
    if n_done < len(stage_names) - 1 and rng.random() < 0.3:
        done[-1] = 1  # a later stage done after an earlier failure: score differs from progress
    ep["stages"] = {"names": list(stage_names), "completed": done.tolist()}
    return ep


def _motion(rng: np.random.Generator, emb: Embodiment, T: int, fps: int):
    """(action (T, 66), state (T, S), the image trajectory (T, 4) in [-1, 1], the torso yaw (T,))."""
    latent = _smooth(rng, T, LATENT_DIM, fps, scale=1.5)
    hand = 1 / (1 + np.exp(-3 * _smooth(rng, T, HAND_COMMAND_DIM, fps, scale=2.0, max_hz=0.3)))  # in (0, 1)
    action = np.concatenate([latent, hand], axis=1)
    body = _smooth(rng, T, emb.num_body_joints, fps, scale=0.6)
    per_hand = emb.num_hand_joints // 2
    hand_joints = np.concatenate(
        [np.repeat(hand[:, :1], per_hand, 1), np.repeat(hand[:, 1:2], emb.num_hand_joints - per_hand, 1)], axis=1
    ) * rng.uniform(0.8, 1.5, emb.num_hand_joints)
    yaw = np.cumsum(_smooth(rng, T, 1, fps, scale=0.02)[:, 0]) + rng.uniform(-np.pi, np.pi)
    tilt = _smooth(rng, T, 3, fps, scale=0.08)
    q = quat_multiply(yaw_to_quat(yaw), axis_angle_to_quat(np.concatenate([tilt[:, :2], np.zeros((T, 1))], 1)))
    torso6d = matrix_to_rot6d(quat_to_matrix(q))
    state = np.concatenate([body, hand_joints, torso6d], axis=1)
    traj = np.tanh(np.concatenate([body[:, :2], latent[:, :2]], axis=1))  # (T, 4) in [-1, 1]
    return action, state, traj, yaw


def _views(rng: np.random.Generator, traj: np.ndarray, views, image_size: tuple[int, int], fps: int) -> dict:
    """The episode's images: a disc and a square moving along `traj` over a shaded floor, and exo depth."""
    T = len(traj)
    out = {}
    room = rng.uniform(40, 200, 3)
    palette = np.stack([room, rng.uniform(0, 255, 3), rng.uniform(0, 255, 3)])
    if IMAGE_EGO in views:
        out[IMAGE_EGO] = _render(traj, image_size, palette, 0.0)[0]
    if IMAGE_EXO in views or DEPTH_EXO in views:
        rgb, disc, square = _render(traj[:, ::-1], image_size, palette[[0, 2, 1]], 1.0)
        if IMAGE_EXO in views:
            out[IMAGE_EXO] = rgb
        if DEPTH_EXO in views:
            H, W = image_size
            floor = np.linspace(3500, 1200, H)[None, :, None] * np.ones((T, 1, W))  # (T, H, W) mm, far at the top
            depth = floor + 50 * _smooth(rng, T, 1, fps)[:, :, None]
            depth = np.where(square, 900.0, depth)
            # the disc moves in depth too
            depth = np.where(disc, (700 + 100 * np.tanh(traj[:, 0]))[:, None, None], depth)
            out[DEPTH_EXO] = np.clip(depth, 0, 65535).round().astype(np.uint16)
    return out


def write_synthetic(
    out: str | Path,
    episodes: int = 4,
    frames: int = 60,
    embodiment: str = "g1_dex3",
    seed: int = 0,
    image_size: tuple[int, int] = (96, 96),
    views: tuple[str, ...] = VIEW_KEYS,
    has_smpl: bool = True,
    fps: int = 30,
    vary_length: bool = True,
    first_task: int = 0,
    **writer_kwargs,
) -> Path:
    """Write a synthetic dataset of `episodes` episodes (lengths vary +-25% around `frames`);
    episode i has the instruction TASKS[(first_task + i) % len(TASKS)]."""
    try:
        from tqdm import tqdm  # lazy: progress bars only here
    except ImportError:  # tqdm is a dependency; keep working without it
        tqdm = None
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    rng = np.random.default_rng(seed)
    out = Path(out)
    with DatasetWriter.create(
        out, embodiment=embodiment, fps=fps, views=tuple(views), image_size=image_size, has_smpl=has_smpl,
        **writer_kwargs
    ) as w:
        it = range(episodes)
        if tqdm is not None and episodes > 8:
            it = tqdm(it, desc="synth episodes", unit="ep")
        for i in it:
            T = frames if not vary_length else max(2, int(round(frames * rng.uniform(0.75, 1.25))))
            w.add_episode(synth_episode(rng, embodiment, T, image_size, tuple(views), has_smpl, fps,
                                        task_id=first_task + i))
    log.info("wrote %d synthetic episodes to %s", episodes, out)
    return out
