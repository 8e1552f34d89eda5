"""Training samples that need the World: synthetic motions tracked through a codec (a DAgger-style round),
the task experts' motions (raw, or through a codec; in worker processes), and human motion retargeted
to the G1; and the closed-loop tracking error of a codec."""

from __future__ import annotations

import logging
import multiprocessing as mp
import tempfile

import numpy as np
from tqdm import tqdm

from omega0.data.human_motion import canonicalize
from omega0.sim.codec.motion import J, g1_joint_limits, synthetic_motion, windows_from_motion
from omega0.sim.collect import expert_reference_samples, make_env, run_expert_episode
from omega0.sim.controller import MotionCodec, SimLatentController
from omega0.sim.retarget import Retargeter
from omega0.sim.scene import new_scene
from omega0.sim.world import World

logger = logging.getLogger(__name__)


def closed_loop_samples(
    codec: MotionCodec, num_motions: int, length: int, seed: int, progress: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(reference window, proprio) pairs visited when the World tracks synthetic motions through `codec`.

    The proprio here is the World's own (pelvis height from the legs, speed-limited base),
    and the states are those the codec's own errors lead to (a DAgger-style round).
    """
    rng = np.random.default_rng(seed)
    limits = g1_joint_limits()
    world = World(new_scene())
    ctl = SimLatentController(world, codec)
    W = codec.config.window
    refs, props = [], []
    try:
        for _ in tqdm(range(num_motions), desc="closed-loop motions", disable=not progress):
            frames = synthetic_motion(rng, length, limits)
            world.reset(joints=frames[0, :J])
            ctl.reset()
            padded = np.concatenate([frames, np.repeat(frames[-1:], W, axis=0)])
            for t in range(1, length):
                window = padded[t : t + W]
                proprio = np.asarray(world.proprio(), dtype=np.float32)
                refs.append(window)
                props.append(proprio)
                ctl.step(codec.encode_numpy(window, proprio), np.zeros(2, dtype=np.float32))
    finally:
        world.close()
    return np.stack(refs).astype(np.float32), np.stack(props).astype(np.float32)


def synthetic_tracking_error(codec: MotionCodec, num_motions: int, length: int, seed: int) -> dict[str, float]:
    """Closed-loop tracking of held-out synthetic motions in the World through the codec."""
    rng = np.random.default_rng(seed)
    limits = g1_joint_limits()
    world = World(new_scene())
    ctl = SimLatentController(world, codec)
    W = codec.config.window
    jerr, verr = [], []
    try:
        for _ in range(num_motions):
            frames = synthetic_motion(rng, length, limits)
            world.reset(joints=frames[0, :J])
            padded = np.concatenate([frames, np.repeat(frames[-1:], W, axis=0)])
            for t in range(1, length):
                ctl.step(codec.encode_numpy(padded[t : t + W], world.proprio()), np.zeros(2, dtype=np.float32))
                p = world.proprio()
                jerr.append(np.abs(p[:J] - frames[t, :J]))
                verr.append(np.abs(p[J + 1 : J + 4] - frames[t, J : J + 3]))
    finally:
        world.close()
    jerr, verr = np.asarray(jerr), np.asarray(verr)
    return {
        "motions": num_motions,
        "steps": int(len(jerr)),
        "joint_mae_rad": float(jerr.mean()),
        "joint_p99_rad": float(np.quantile(jerr, 0.99)),
        "base_velocity_mae_mps": float(verr[:, :2].mean()),
        "yaw_rate_mae_radps": float(verr[:, 2].mean()),
    }


def _expert_job(job: tuple[str, int, str | None]) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """One expert episode -> (windows, proprio, stages): raw tracking, or through the codec saved at job[2]."""
    task, seed, codec_dir = job
    import torch  # lazy: torch only where tensors are needed

    torch.set_num_threads(1)
    if codec_dir is None:
        r, p = expert_reference_samples(task, seed)
        return r, p, []

    codec = MotionCodec.load(codec_dir)
    env = make_env(task, codec=codec, render=False)
    try:
        ep = run_expert_episode(env, seed, codec, record_images=False)
    finally:
        env.close()
    return ep.windows, ep.proprios, ep.stages


def _run_expert_jobs(jobs, workers: int, desc: str) -> list:
    if workers <= 1:
        return [_expert_job(j) for j in tqdm(jobs, desc=desc)]
    with mp.get_context("spawn").Pool(workers) as pool:
        return list(tqdm(pool.imap(_expert_job, jobs), total=len(jobs), desc=desc))


def expert_codec_samples(
    codec: MotionCodec, tasks: list[str], episodes: int | dict[str, int], seed: int, workers: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """(reference window, proprio) pairs visited when the experts run through `codec` (DAgger-style)."""
    with tempfile.TemporaryDirectory() as tmp:
        codec.save(tmp)
        jobs = [(t, seed + i, tmp) for t in tasks for i in range(_episodes_of(episodes, t))]
        out = _run_expert_jobs(jobs, workers, "experts through the codec")
    for (task, s, _), (_, _, stages) in zip(jobs, out, strict=True):
        logger.info("closed-loop expert %s seed %d: stages %s", task, s, stages)
    return np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])


def _episodes_of(episodes: int | dict[str, int], task: str) -> int:
    """Episodes of `task`: one count for every task, or a per-task dict with a "*" default."""
    return episodes if isinstance(episodes, int) else episodes.get(task, episodes["*"])


def expert_samples(tasks: list[str], episodes: int | dict[str, int], window: int, seed: int,
                   workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(reference window, proprio) pairs from the task experts, the world tracking their raw references."""
    jobs = [(t, seed + i, None) for t in tasks for i in range(_episodes_of(episodes, t))]
    out = _run_expert_jobs(jobs, workers, "expert motions")
    for (task, _, _), (r, _, _) in zip(jobs, out, strict=True):
        if r.shape[1] != window:
            raise ValueError(f"expert {task!r} gives {r.shape[1]}-frame windows, the codec needs {window}")
    return np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])


def human_samples(raws: list, window: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(reference window, proprio) pairs from human motions (RawMotions, e.g. from
    `omega0.data.human_motion.load_motions`) retargeted to the G1, each motion's whole reference."""
    rng = np.random.default_rng(seed)
    retargeter = Retargeter()
    refs, props = [], []
    for raw in raws:
        r, p = windows_from_motion(retargeter.retarget(canonicalize(raw)).reference(), window, rng)
        logger.info("human motion %s: %d samples", raw.name, len(r))
        refs.append(r)
        props.append(p)
    return np.concatenate(refs), np.concatenate(props)
