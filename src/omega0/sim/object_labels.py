"""Camera frames labelled with where the task's objects are: privileged supervision for vision.

The simulator knows every object's pose; a policy sees only images. `labelled_frames` runs the
task's scripted expert (through the latent controller, with DART noise and a jittered grasp
stance, so the robot looks from the many places a policy's own rollouts reach) and keeps every
`every`-th frame: the ego and exo images and each task object's position in the robot's heading
frame (x forward, y left, z up, metres, relative to the pelvis). `omega0 train vision --labels`
trains the image encoder to read those positions from its tokens (omega0.training.vision).

The objects are the layout's records that name a body (apple, basket, table, drawer, fridge,
fruits, mop...), in the layout's order, so every frame of one task has the same target vector.
These labels are training-time privileged information only: no policy input carries them.
"""

from __future__ import annotations

import logging

import numpy as np
from tqdm import tqdm

from omega0.data.keys import IMAGE_EGO, IMAGE_EXO
from omega0.data.object_labels import LabelledFrames, load_labels, save_labels  # noqa: F401 (re-exported)
from omega0.sim.collect import load_codec, make_env
from omega0.sim.episode import ExpertDriver, run_episode
from omega0.sim.object_poses import heading_frame_positions, object_bodies  # noqa: F401 (re-exported)

log = logging.getLogger(__name__)

VIEWS = (IMAGE_EGO, IMAGE_EXO)


def labelled_frames(task: str, seeds: list[int], every: int = 6, action_noise: float = 0.08,
                    stance_jitter: float = 0.12, progress: bool = True, max_steps: int | None = None,
                    keep_failed: bool = False) -> LabelledFrames:
    """Run the expert on each seed and keep every `every`-th frame with its object positions.

    Episodes the expert fails are dropped unless `keep_failed`: in them an object may have fallen and
    rolled metres away (the apple off the table), targets that would dominate a regression's error. A run
    capped by `max_steps` cannot finish and is kept."""

    if every < 1:
        raise ValueError(f"labelled_frames: every must be >= 1, got {every}")
    codec = load_codec()
    env = make_env(task, codec=codec, render=True)
    images: dict[str, list[np.ndarray]] = {v: [] for v in VIEWS}
    positions: list[np.ndarray] = []
    frame_seeds: list[int] = []
    bodies: list[str] | None = None
    try:
        for seed in tqdm(seeds, desc=f"labelled frames {task}", disable=not progress):
            driver = ExpertDriver(env, seed, codec, action_noise=action_noise,
                                  stance_jitter=stance_jitter if task == "pick_and_place" else 0.0)
            count = [0]
            kept: dict[str, list] = {"images": [], "positions": []}

            def observe(obs, count=count, kept=kept):
                nonlocal bodies
                if bodies is None:
                    bodies = object_bodies(env.layout)
                if count[0] % every == 0:
                    kept["images"].append({v: np.asarray(obs[v]) for v in VIEWS})
                    kept["positions"].append(heading_frame_positions(env.world, bodies))
                count[0] += 1

            run = run_episode(env, seed, driver, max_steps, observe=observe)
            if not (keep_failed or max_steps is not None or (run.stages and all(run.stages))):
                log.info("labelled_frames: %s seed %d: the expert failed; its frames are dropped", task, seed)
                continue
            for frame, pos in zip(kept["images"], kept["positions"], strict=True):
                for v in VIEWS:
                    images[v].append(frame[v])
                positions.append(pos)
                frame_seeds.append(seed)
    finally:
        env.close()
    if not positions:
        raise ValueError(f"labelled_frames: no frames for task {task!r} (seeds {seeds[:3]}...)")
    return LabelledFrames(task, list(bodies or []), {v: np.stack(f) for v, f in images.items()},
                          np.stack(positions).astype(np.float32), np.asarray(frame_seeds))

