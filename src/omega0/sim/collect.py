"""Recording expert demonstrations through the latent controller (`omega0 sim collect`, `merge`).

As teleoperation goes through SONIC, the expert's reference goes encoder -> latent ->
decoder -> robot: at each 30 Hz step the expert's next W=10 reference frames and the
world's proprioception are encoded to the 64-D FSQ latent, the env decodes it (latent +
proprio -> next WholeBodyTarget) and steps the world. The recorded action is
[latent 64, hand 2]; the recorded images and 49-D state are those of the motion the decoder
actually produced. Frame t holds the observation before action t is applied.

The dataset has no SMPL stream (the simulator has no human motion; `has_smpl=False`).
Parallel workers each own one renderer and write a temporary shard; the shards are merged
into the output in seed order at the end, and the output directory appears atomically.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from omega0.data.keys import ACTION, STATE, VIEW_KEYS

logger = logging.getLogger(__name__)

EMBODIMENT = "g1_dex3"


@dataclass(frozen=True)
class CollectConfig:
    """One `omega0 sim collect` run."""

    task: str
    episodes: int
    workers: int = 1
    seed: int = 0
    keep_failed: bool = False
    max_steps: int | None = None  # cap on control steps per episode (default: the task's time limit)
    controller_dir: str | None = None  # motion codec checkpoint (default: the shipped one)
    image_size: tuple[int, int] = (96, 96)
    progress: bool = True
    replay_check: bool = True  # also replay each episode's recorded actions open-loop and report its success
    # DART-style noise injection: the latent the controller EXECUTES gets N(0, action_noise²) per dim
    # (raw latent units; recorded latents have std ~0.23 per dim), the latent RECORDED is the
    # expert's clean, corrective one for the state it is in. The demonstrations then cover states
    # off the expert's path, which a policy's own errors lead it to (compounding error).
    action_noise: float = 0.0

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"collect: --episodes must be >= 1, got {self.episodes}")
        if self.workers < 1:
            raise ValueError(f"collect: --workers must be >= 1, got {self.workers}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"collect: --max-steps must be >= 1, got {self.max_steps}")
        if not 0 <= self.action_noise < 1:
            raise ValueError(f"collect: --action-noise must be in [0, 1), got {self.action_noise}")


# --------------------------------------------------------------------------- env plumbing
def load_codec(controller_dir: str | None = None):
    from omega0.sim.controller import MotionCodec

    return MotionCodec.load(controller_dir) if controller_dir else MotionCodec.load_default()


def make_env(task: str, codec=None, max_steps: int | None = None, render: bool = True):
    """The HouseholdEnv for `task`, decoding latents with `codec` (default: the shipped one)."""
    from omega0.sim.env import HouseholdEnv

    return HouseholdEnv(task, codec=codec, max_steps=max_steps, render=render)


def make_task_expert(env, seed: int):
    from omega0.sim.experts import make_expert

    # seed + 1: the same expert randomness as omega0.sim.experts.validate (raw tracking).
    return make_expert(env.task.name, env.world, env.layout, np.random.default_rng(seed + 1))


SETTLE_STEPS = 30  # steps run on after the expert's script ends (a released object falls, a door swings)


class _EndWatch:
    """Ends an expert episode: a failed script at once, a finished one after SETTLE_STEPS."""

    def __init__(self) -> None:
        self.after_done = 0

    def over(self, expert) -> bool:
        if not getattr(expert, "done", False):
            return False
        if getattr(expert, "failure", None) is not None:
            return True
        self.after_done += 1
        return self.after_done > SETTLE_STEPS


def reference_window(expert, world) -> tuple[np.ndarray, np.ndarray]:
    """The expert's next W reference frames as (W, 33) and the first frame's hand command (2,)."""
    from omega0.sim.controller import frames_from_targets

    refs = expert.reference(world)
    return frames_from_targets(refs), np.asarray(refs[0].hand, dtype=np.float32)


@dataclass
class Episode:
    """What one expert episode produced (arrays are per control step)."""

    task: str
    seed: int
    instruction: str
    stages: list[int]
    stage_names: list[str]
    actions: np.ndarray  # (T, 66) [latent 64, hand 2]
    states: np.ndarray  # (T, 49)
    references: np.ndarray  # (T, 33): the reference frame each step aimed at
    achieved: np.ndarray  # (T, 33): the frame the world reached after the step (proprio, frame order)
    base_step_err: np.ndarray  # (T,): base position after the step vs the reference velocity integrated
    images: dict[str, np.ndarray] = field(default_factory=dict)  # view key -> (T, H, W[, 3])
    failure: str | None = None  # why the expert's script gave up, if it did
    windows: np.ndarray | None = None  # (T, W, 33): the full reference windows encoded
    proprios: np.ndarray | None = None  # (T, 33): the proprio each window was encoded with

    @property
    def success(self) -> bool:
        return bool(self.stages) and all(self.stages)

    @property
    def length(self) -> int:
        return len(self.actions)


def run_expert_episode(
    env,
    seed: int,
    codec,
    record_images: bool = True,
    through_codec: bool = True,
    max_steps: int | None = None,
    action_noise: float = 0.0,
) -> Episode:
    """Run the task expert on `seed`; its reference goes through the codec unless through_codec=False.

    With through_codec=False the world tracks the raw reference (env.step_target), which gives
    codec-independent training motions and a baseline for tracking error. With action_noise > 0
    the executed latent is perturbed (seeded by `seed`), the recorded one is the clean latent.
    """
    from omega0.sim.controller import proprio_to_frame
    import torch

    obs = env.reset(seed=seed)
    expert = make_task_expert(env, seed)
    world = env.world
    limit = max_steps if max_steps is not None else env.max_steps
    actions, states, refs, achieved, base_err, windows, proprios = [], [], [], [], [], [], []
    frames: dict[str, list[np.ndarray]] = {k: [] for k in VIEW_KEYS} if record_images else {}
    info: dict = env.info()
    watch = _EndWatch()
    noise_rng = np.random.default_rng([seed, 7])
    for _ in range(limit):
        window, hand = reference_window(expert, world)
        proprio = np.asarray(world.proprio(), dtype=np.float32)
        latent = codec.encode_numpy(window, proprio)
        action = np.concatenate([latent, hand]).astype(np.float32)
        executed = action
        if action_noise > 0:
            executed = action.copy()
            executed[: len(latent)] = np.clip(latent + action_noise * noise_rng.standard_normal(len(latent)), -1, 1)
        states.append(np.asarray(obs[STATE], dtype=np.float32))
        for k in frames:
            frames[k].append(obs[k])
        actions.append(action)
        refs.append(window[0])
        windows.append(window)
        proprios.append(proprio)
        x0, y0, yaw0, _ = world.base_pose()
        if through_codec:
            obs, _, terminated, truncated, info = env.step(executed)
        else:
            from omega0.sim.types import WholeBodyTarget

            obs, _, terminated, truncated, info = env.step_target(
                WholeBodyTarget.from_vector(np.concatenate([window[0], hand]))
            )
        achieved.append(proprio_to_frame(torch.as_tensor(np.asarray(world.proprio(), dtype=np.float32))).numpy())
        # Where the reference velocity would have put the base after one step (heading frame -> world).
        vx, vy = window[0][29], window[0][30]
        dt = 1.0 / env.fps
        ex = x0 + dt * (np.cos(yaw0) * vx - np.sin(yaw0) * vy)
        ey = y0 + dt * (np.sin(yaw0) * vx + np.cos(yaw0) * vy)
        x1, y1, _, _ = world.base_pose()
        base_err.append(float(np.hypot(x1 - ex, y1 - ey)))
        if terminated or truncated or watch.over(expert):
            break
    stages = [int(v) for v in info.get("stages", [])]
    return Episode(
        task=env.task.name,
        seed=seed,
        instruction=str(env.instruction),
        stages=stages,
        stage_names=list(env.task.stages),
        actions=np.stack(actions),
        states=np.stack(states),
        references=np.stack(refs),
        achieved=np.stack(achieved),
        base_step_err=np.asarray(base_err),
        images={k: np.stack(v) for k, v in frames.items()},
        failure=getattr(expert, "failure", None),
        windows=np.stack(windows).astype(np.float32),
        proprios=np.stack(proprios).astype(np.float32),
    )


def replay_actions(env, seed: int, actions: np.ndarray) -> list[int]:
    """Reset to `seed` and drive the env open-loop with recorded [latent, hand] actions; -> latched stages."""
    env.reset(seed=seed)
    info = env.info()
    for a in actions:
        _, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            break
    return [int(v) for v in info["stages"]]


def episode_to_record(ep: Episode) -> dict:
    """The DatasetWriter.add_episode dict of one episode (no SMPL)."""
    rec = {k: v for k, v in ep.images.items()}
    rec[STATE] = ep.states.astype(np.float32)
    rec[ACTION] = ep.actions.astype(np.float32)
    rec["task"] = ep.instruction
    rec["stages"] = {"names": ep.stage_names, "completed": ep.stages}
    return rec


def expert_reference_samples(task: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(reference windows (T, W, 33), proprio (T, 33)) with the world tracking the raw reference."""
    env = make_env(task, render=False)
    try:
        obs = env.reset(seed=seed)
        del obs
        expert = make_task_expert(env, seed)
        refs, props = [], []
        from omega0.sim.types import WholeBodyTarget

        watch = _EndWatch()
        for _ in range(env.max_steps):
            window, hand = reference_window(expert, env.world)
            refs.append(window)
            props.append(np.asarray(env.world.proprio(), dtype=np.float32))
            _, _, term, trunc, _ = env.step_target(WholeBodyTarget.from_vector(np.concatenate([window[0], hand])))
            if term or trunc or watch.over(expert):
                break
        return np.stack(refs).astype(np.float32), np.stack(props).astype(np.float32)
    finally:
        _close(env)


def tracking_error(codec, task: str, seeds: list[int]) -> dict:
    """Closed-loop tracking through encoder -> latent -> decoder on expert episodes.

    Per step: the joints/base the world reached vs the reference frame it was given.
    Also reports the expert's success through the codec on these seeds.
    """
    env = make_env(task, codec=codec, render=False)
    try:
        eps = [run_expert_episode(env, s, codec, record_images=False) for s in seeds]
    finally:
        _close(env)
    ach = np.concatenate([e.achieved for e in eps])
    ref = np.concatenate([e.references for e in eps])
    err = np.abs(ach - ref)
    return {
        "episodes": len(eps),
        "steps": int(len(ref)),
        "joint_mae_rad": float(err[:, :29].mean()),
        "joint_max_rad": float(err[:, :29].max()),
        "base_velocity_mae_mps": float(err[:, 29:31].mean()),
        "yaw_rate_mae_radps": float(err[:, 31].mean()),
        "height_mae_m": float(err[:, 32].mean()),
        "base_pos_err_m": float(np.concatenate([e.base_step_err for e in eps]).mean()),
        "success_rate": float(np.mean([e.success for e in eps])),
    }


def _close(env) -> None:
    close = getattr(env, "close", None)
    if close is not None:
        close()


# ------------------------------------------------------------------------------- writing
def _writer_create(root: Path, image_size: tuple[int, int]):
    """RGB is recorded losslessly (FFV1): a policy trains on exactly the frames it is shown live."""
    from omega0.data import DatasetWriter
    from omega0.data.video import VIDEO_PRESETS

    return DatasetWriter.create(
        root, embodiment=EMBODIMENT, fps=30, views=VIEW_KEYS, image_size=image_size, has_smpl=False,
        robot_type="unitree_g1_dex3_sim", video_config=VIDEO_PRESETS["lossless"],
    )


def _worker(cfg: CollectConfig, seeds: list[int], shard: str, queue) -> None:
    """Collect `seeds` into the dataset `shard`; report each episode on `queue`."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import torch

        torch.set_num_threads(1)
        codec = load_codec(cfg.controller_dir)
        env = make_env(cfg.task, codec=codec, max_steps=cfg.max_steps, render=True)
        replay_env = make_env(cfg.task, codec=codec, max_steps=cfg.max_steps, render=False) if cfg.replay_check else None
        writer = None
        try:
            for seed in seeds:
                t0 = time.time()
                ep = run_expert_episode(env, seed, codec, max_steps=cfg.max_steps, action_noise=cfg.action_noise)
                kept = ep.success or cfg.keep_failed
                if kept:
                    if writer is None:
                        writer = _writer_create(Path(shard), cfg.image_size)
                    writer.add_episode(episode_to_record(ep))
                elapsed = time.time() - t0
                replay = replay_actions(replay_env, seed, ep.actions) if replay_env is not None else None
                queue.put(("episode", seed, ep.success, kept, ep.length, elapsed, ep.stages, replay))
        finally:
            if writer is not None:
                writer.close()
            _close(env)
            if replay_env is not None:
                _close(replay_env)
        queue.put(("done", shard, None, None, None, None, None, None))
    except BaseException as exc:  # report and re-raise: the parent names the failing worker
        import traceback

        queue.put(("error", shard, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}", None, None, None, None, None))
        raise


def collect(out: str | os.PathLike, cfg: CollectConfig) -> dict:
    """Record cfg.episodes expert episodes (seeds cfg.seed + i) into a new dataset at `out`."""
    from tqdm import tqdm

    from omega0.sim.tasks import TASKS

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"collect: output {out} already exists")
    if cfg.task not in TASKS:
        import difflib

        close = difflib.get_close_matches(cfg.task, TASKS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise KeyError(f"collect: unknown task {cfg.task!r}{hint}; known: {sorted(TASKS)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.collect.", dir=out.parent))
    seeds = [cfg.seed + i for i in range(cfg.episodes)]
    workers = min(cfg.workers, len(seeds))
    blocks = [[int(s) for s in b] for b in np.array_split(np.asarray(seeds), workers)]  # contiguous: merge keeps seed order
    shards = [str(tmp / f"shard_{k:03d}") for k in range(workers)]
    t0 = time.time()
    results: dict[int, tuple] = {}
    try:
        if workers == 1:
            queue = _ListQueue()
            # Run in-process (no renderer contention); the progress bar advances per episode.
            bar = tqdm(total=len(seeds), desc=f"collect {cfg.task}", disable=not cfg.progress)
            queue.on_put = lambda msg: (bar.update(1) if msg[0] == "episode" else None)
            _worker(cfg, blocks[0], shards[0], queue)
            bar.close()
            messages = queue.items
        else:
            ctx = mp.get_context("spawn")
            queue = ctx.Queue()
            procs = [ctx.Process(target=_worker, args=(cfg, b, s, queue), daemon=True) for b, s in zip(blocks, shards)]
            for p in procs:
                p.start()
            messages, done = [], 0
            with tqdm(total=len(seeds), desc=f"collect {cfg.task} ({workers} workers)", disable=not cfg.progress) as bar:
                while done < workers:
                    msg = queue.get()
                    messages.append(msg)
                    if msg[0] == "episode":
                        bar.update(1)
                    elif msg[0] == "done":
                        done += 1
                    elif msg[0] == "error":
                        for p in procs:
                            p.terminate()
                        raise RuntimeError(f"collect worker for {msg[1]} failed: {msg[2]}")
            for p in procs:
                p.join()
        for msg in messages:
            if msg[0] == "episode":
                results[msg[1]] = msg[2:]
        kept_shards = [s for s in shards if Path(s).exists()]
        if len(kept_shards) == 1:  # nothing to merge: the shard is the dataset
            os.replace(kept_shards[0], out)
        elif kept_shards:
            final = tmp / "dataset"
            merge_datasets(final, kept_shards, progress=False)
            os.replace(final, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    elapsed = time.time() - t0
    succeeded = sum(1 for r in results.values() if r[0])
    kept = sum(1 for r in results.values() if r[1])
    summary = {
        "task": cfg.task,
        "attempted": len(seeds),
        "succeeded": succeeded,
        "success_rate": succeeded / len(seeds),
        "kept": kept,
        "dropped": len(seeds) - kept,
        "failed_seeds": sorted(s for s, r in results.items() if not r[0]),
        "frames": int(sum(r[2] for r in results.values() if r[1])),
        "seconds": round(elapsed, 2),
        "seconds_per_episode": elapsed / len(seeds),
        "recording_seconds_per_episode": float(np.mean([r[3] for r in results.values()])),
        "workers": workers,
        "out": str(out) if kept else None,
    }
    replays = [r[5] for r in results.values() if r[5] is not None]
    if replays:
        summary["replay_succeeded"] = sum(1 for st in replays if st and all(st))
        summary["replay_success_rate"] = summary["replay_succeeded"] / len(replays)
        summary["replay_matches_expert"] = sum(1 for r in results.values() if r[5] == list(r[4]))
    if summary["failed_seeds"]:
        logger.warning(
            "%s: expert failed on seeds %s (%s)", cfg.task, summary["failed_seeds"],
            "kept" if cfg.keep_failed else "dropped",
        )
    return summary


class _ListQueue:
    """The in-process stand-in for a multiprocessing queue (single worker)."""

    def __init__(self) -> None:
        self.items: list = []
        self.on_put = None

    def put(self, msg) -> None:
        self.items.append(msg)
        if self.on_put is not None:
            self.on_put(msg)


def merge_datasets(out: str | os.PathLike, inputs, progress: bool = True) -> int:
    """Append every episode of `inputs` (in order) to a new dataset at `out`; returns the episode count.

    The inputs must agree on embodiment, fps, views and image size; episodes keep their task
    strings and stage marks.
    """
    from tqdm import tqdm

    from omega0.data import DatasetMeta, DatasetWriter, OmegaDataset
    from omega0.data.writer import video_config_from_info
    from omega0.data.keys import SMPL

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"merge: output {out} already exists")
    inputs = [Path(p) for p in inputs]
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

    for p, m in zip(inputs, metas):
        if sig(m) != sig(first):
            raise ValueError(f"merge: {p} has (embodiment, fps, views, image size, smpl) {sig(m)}, {inputs[0]} has {sig(first)}")
    has_smpl = bool(first.has_smpl)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.merge.", dir=out.parent if out.parent.exists() else None))
    root = tmp / "dataset"
    n = 0
    try:
        writer = DatasetWriter.create(
            root, embodiment=first.embodiment.name, fps=first.fps, views=tuple(first.views),
            image_size=tuple(first.image_size or (96, 96)), has_smpl=has_smpl,
            robot_type=first.info.get("robot_type"), video_config=video_config_from_info(first.info),
        )
        with writer:
            total = sum(m.num_episodes for m in metas)
            bar = tqdm(total=total, desc="merge", disable=not progress)
            for p, m in zip(inputs, metas):
                ds = OmegaDataset(p, views=tuple(m.views), load_future=False)
                for idx in range(m.num_episodes):
                    keys = [*m.views, STATE, ACTION] + ([SMPL] if has_smpl else [])
                    arrays = ds.read_episode(idx, keys=keys + ["task", "stages"])
                    rec = {k: arrays[k] for k in keys}
                    rec["task"] = arrays["task"]
                    if arrays.get("stages") is not None:
                        rec["stages"] = arrays["stages"]
                    writer.add_episode(rec)
                    n += 1
                    bar.update(1)
            bar.close()
        out.parent.mkdir(parents=True, exist_ok=True)
        os.replace(root, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return n
