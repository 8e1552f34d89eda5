"""What a task looks like: a contact sheet of one episode (`omega0 sim render`).

It runs the task's expert through the latent controller (omega0.sim.collect), so it sits above
both the collector and the renderer, which only draws (omega0.sim.render).
"""

from __future__ import annotations

import numpy as np

from omega0.data import OmegaDataset
from omega0.data.keys import DEPTH_EXO, IMAGE_EGO, IMAGE_EXO
from omega0.sim.collect import make_env, run_expert_episode
from omega0.sim.render import contact_sheet, depth_to_rgb


def task_contact_sheet(task: str, seed: int = 0, codec=None, dataset=None) -> tuple[np.ndarray, list[int], list | None]:
    """Rows ego / exo / exo depth at the start, middle and end of one episode of `task`.

    The episode is the task expert's through the latent controller `codec` on `seed`, or with
    `dataset` (a `sim collect` dataset directory) its episode 0. Returns (sheet, steps shown, stages).
    """
    if dataset is not None:
        ds = OmegaDataset(dataset, views=(IMAGE_EGO, IMAGE_EXO, DEPTH_EXO), load_future=False)
        arrays = ds.read_episode(0, keys=[IMAGE_EGO, IMAGE_EXO, DEPTH_EXO, "stages"])
        images = {k: arrays[k] for k in (IMAGE_EGO, IMAGE_EXO, DEPTH_EXO)}
        T, stages = len(images[IMAGE_EGO]), (arrays["stages"] or {}).get("completed")
    else:
        env = make_env(task, codec=codec, render=True)
        try:
            ep = run_expert_episode(env, seed, codec)
        finally:
            env.close()
        images, T, stages = ep.images, ep.length, ep.stages
    picks = [0, T // 2, T - 1]
    depth = images[DEPTH_EXO][picks]
    depth = depth[..., 0] if depth.ndim == 4 else depth
    rows = [images[IMAGE_EGO][picks], images[IMAGE_EXO][picks], np.stack([depth_to_rgb(d) for d in depth])]
    return contact_sheet([im for row in rows for im in row], cols=3), picks, stages
