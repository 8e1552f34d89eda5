"""Frames labelled with the task objects' positions: the file `omega0 sim object-labels` writes.

One .npz per task: `images/<view key>` (N, H, W, 3) uint8 for each view, `positions` (N, objects, 3)
float32 in the robot's heading frame (metres, relative to the pelvis), `bodies` (the objects'
names), `seeds` (the layout of each frame) and `task`. No pickles: arrays and strings only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from omega0.fileio import atomic_write


@dataclass
class LabelledFrames:
    task: str
    bodies: list[str]
    images: dict[str, np.ndarray]  # view -> (N, H, W, 3) uint8
    positions: np.ndarray  # (N, objects, 3) float32
    seeds: np.ndarray  # (N,) the layout each frame came from


def save_labels(frames: LabelledFrames, path) -> None:
    """Write the frames as one .npz (written atomically; read back with `load_labels`)."""
    arrays = {f"images/{v}": a for v, a in frames.images.items()}

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, task=np.array(frames.task), bodies=np.array(frames.bodies), positions=frames.positions,
                     seeds=frames.seeds, **arrays)

    atomic_write(path, write)


def load_labels(path) -> LabelledFrames:
    """Read a `save_labels` file; a file that is not one is refused with its name."""
    try:
        with np.load(path, allow_pickle=False) as z:
            images = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("images/")}
            frames = LabelledFrames(str(z["task"]), [str(b) for b in z["bodies"]], images,
                                    z["positions"].astype(np.float32), z["seeds"])
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: not an object-labels file (`omega0 sim object-labels`): {exc}") from exc
    n = len(frames.positions)
    if frames.positions.shape[1:] != (len(frames.bodies), 3) or any(len(a) != n for a in images.values()):
        raise ValueError(f"{path}: positions {frames.positions.shape} do not match {len(frames.bodies)} bodies "
                         f"and {[len(a) for a in images.values()]} images")
    if not np.all(np.isfinite(frames.positions)):
        raise ValueError(f"{path}: positions hold non-finite values")
    return frames
