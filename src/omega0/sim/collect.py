"""Recording expert demonstrations through the latent controller (`omega0 sim collect`).

As teleoperation goes through SONIC, the expert's reference goes encoder -> latent ->
decoder -> robot: at each 30 Hz step the expert's next W=10 reference frames and the
world's proprioception are encoded to the 64-D FSQ latent, the env decodes it (latent +
proprio -> next WholeBodyTarget) and steps the world. The recorded action is
[latent 64, hand 2]; the recorded images and 49-D state are those of the motion the decoder
actually produced. Frame t holds the observation before action t is applied. The episode
loop and the expert driver are omega0.sim.episode's, shared with evaluation.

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
from tqdm import tqdm

from omega0.data import DatasetWriter
from omega0.data.keys import ACTION, STATE, VIEW_KEYS
from omega0.data.merge import merge_datasets
from omega0.data.video import VIDEO_PRESETS
from omega0.embodiment import get_embodiment
from omega0.sim.controller import MotionCodec, proprio_to_frame
from omega0.sim.env import HouseholdEnv
from omega0.sim.episode import ExpertDriver, replay, run_episode
from omega0.sim.tasks import TASKS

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
    # Where the expert stands to grasp varies by U(-j, j) m forward and sideways (ScriptedExpert.jittered;
    # pick_and_place), so the demonstrations show the arm reaching from varied stances.
    stance_jitter: float = 0.0
    # "g1_dex3_oracle": the state also carries the task objects' positions (a perception oracle, diagnostic)
    embodiment: str = EMBODIMENT

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"collect: --episodes must be >= 1, got {self.episodes}")
        if self.workers < 1:
            raise ValueError(f"collect: --workers must be >= 1, got {self.workers}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"collect: --max-steps must be >= 1, got {self.max_steps}")
        if not 0 <= self.action_noise < 1:
            raise ValueError(f"collect: --action-noise must be in [0, 1), got {self.action_noise}")
        if not 0 <= self.stance_jitter <= 0.15:
            raise ValueError(f"collect: --stance-jitter must be in [0, 0.15] m, got {self.stance_jitter}")


# --------------------------------------------------------------------------- env plumbing
def load_codec(controller_dir: str | None = None):
    return MotionCodec.load(controller_dir) if controller_dir else MotionCodec.load_default()


def make_env(task: str, codec=None, max_steps: int | None = None, render: bool = True, lazy_images: bool = False,
             embodiment: str = EMBODIMENT):
    """The HouseholdEnv for `task`, decoding latents with `codec` (default: the shipped one); its state is
    `embodiment`'s (`g1_dex3`, or the diagnostic `g1_dex3_oracle` whose state carries object positions)."""
    emb = get_embodiment(embodiment)
    if emb.body_joints != get_embodiment(EMBODIMENT).body_joints or emb.hand_joints != get_embodiment(
            EMBODIMENT).hand_joints:
        raise ValueError(f"the simulator's robot is {EMBODIMENT!r}; embodiment {embodiment!r} has other joints")
    return HouseholdEnv(task, codec=codec, max_steps=max_steps, render=render, lazy_images=lazy_images,
                        privileged_objects=emb.privileged_objects)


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
    stance_jitter: float = 0.0,
) -> Episode:
    """Run the task expert on `seed`; its reference goes through the codec unless through_codec=False.

    With through_codec=False the world tracks the raw reference (env.step_target), which gives
    codec-independent training motions and a baseline for tracking error. With action_noise > 0
    the executed latent is perturbed (seeded by `seed`), the recorded one is the clean latent.
    """
    import torch  # lazy: torch only where tensors are needed

    driver = ExpertDriver(env, seed, codec, raw=not through_codec, action_noise=action_noise,
                          stance_jitter=stance_jitter)
    states, achieved, base_err = [], [], []
    frames: dict[str, list[np.ndarray]] = {k: [] for k in VIEW_KEYS} if record_images else {}
    pose_before: list[float] = []

    def act(obs):
        action = driver(obs)
        if action is not None:  # frame t: the observation before action t
            states.append(np.asarray(obs[STATE], dtype=np.float32))
            for k in frames:
                frames[k].append(obs[k])
            pose_before[:] = env.world.base_pose()[:3]
        return action

    def after_step(obs):
        proprio = np.asarray(env.world.proprio(), dtype=np.float32)
        achieved.append(proprio_to_frame(torch.as_tensor(proprio)).numpy())
        base_err.append(_base_step_error(pose_before, driver.decided[-1].window[0], env.world.base_pose(),
                                         1.0 / env.fps))

    run = run_episode(env, seed, act, max_steps, after_step=after_step)
    decided = driver.decided
    return Episode(
        task=env.task.name,
        seed=seed,
        instruction=str(env.instruction),
        stages=run.stages,
        stage_names=list(env.task.stages),
        actions=np.stack([d.action for d in decided]),
        states=np.stack(states),
        references=np.stack([d.window[0] for d in decided]),
        achieved=np.stack(achieved),
        base_step_err=np.asarray(base_err),
        images={k: np.stack(v) for k, v in frames.items()},
        failure=driver.failure,
        windows=np.stack([d.window for d in decided]).astype(np.float32),
        proprios=np.stack([d.proprio for d in decided]).astype(np.float32),
    )


def _base_step_error(pose_before, reference_frame: np.ndarray, pose_after, dt: float) -> float:
    """Distance of the base after a step from where the reference velocity (heading frame) would put it."""
    x0, y0, yaw0 = pose_before
    vx, vy = reference_frame[29], reference_frame[30]
    ex = x0 + dt * (np.cos(yaw0) * vx - np.sin(yaw0) * vy)
    ey = y0 + dt * (np.sin(yaw0) * vx + np.cos(yaw0) * vy)
    return float(np.hypot(pose_after[0] - ex, pose_after[1] - ey))


def replay_actions(env, seed: int, actions: np.ndarray) -> list[int]:
    """Reset to `seed` and drive the env open-loop with recorded [latent, hand] actions; -> latched stages."""
    return replay(env, seed, actions).stages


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
        driver = ExpertDriver(env, seed, raw=True)
        run_episode(env, seed, driver)
    finally:
        _close(env)
    return (np.stack([d.window for d in driver.decided]).astype(np.float32),
            np.stack([d.proprio for d in driver.decided]).astype(np.float32))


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
def _writer_create(root: Path, image_size: tuple[int, int], embodiment: str = EMBODIMENT):
    """RGB is recorded losslessly (FFV1): a policy trains on exactly the frames it is shown live."""
    return DatasetWriter.create(
        root, embodiment=embodiment, fps=30, views=VIEW_KEYS, image_size=image_size, has_smpl=False,
        robot_type="unitree_g1_dex3_sim", video_config=VIDEO_PRESETS["lossless"],
    )


@dataclass(frozen=True)
class EpisodeReport:
    """A worker's report of one episode (crosses process boundaries)."""

    seed: int
    success: bool  # the expert latched every stage
    kept: bool  # written to the shard
    frames: int
    seconds: float  # recording time
    stages: list[int]
    replay_stages: list[int] | None  # the open-loop replay's stages (None: no replay check)


@dataclass(frozen=True)
class WorkerDone:
    """A worker's last message: its shard is complete, or it failed with `error`."""

    shard: str
    error: str | None = None


def _worker(cfg: CollectConfig, seeds: list[int], shard: str, queue) -> None:
    """Collect `seeds` into the dataset `shard`; put an EpisodeReport per episode, then a WorkerDone."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import torch  # lazy: torch only where tensors are needed

        torch.set_num_threads(1)
        codec = load_codec(cfg.controller_dir)
        env = make_env(cfg.task, codec=codec, max_steps=cfg.max_steps, render=True, embodiment=cfg.embodiment)
        replay_env = (make_env(cfg.task, codec=codec, max_steps=cfg.max_steps, render=False)
                      if cfg.replay_check else None)
        writer = None
        try:
            for seed in seeds:
                t0 = time.time()
                ep = run_expert_episode(env, seed, codec, max_steps=cfg.max_steps, action_noise=cfg.action_noise,
                                        stance_jitter=cfg.stance_jitter)
                kept = ep.success or cfg.keep_failed
                if kept:
                    if writer is None:
                        writer = _writer_create(Path(shard), cfg.image_size, cfg.embodiment)
                    writer.add_episode(episode_to_record(ep))
                elapsed = time.time() - t0
                replay = replay_actions(replay_env, seed, ep.actions) if replay_env is not None else None
                queue.put(EpisodeReport(seed, ep.success, kept, ep.length, elapsed, ep.stages, replay))
        finally:
            if writer is not None:
                writer.close()
            _close(env)
            if replay_env is not None:
                _close(replay_env)
        queue.put(WorkerDone(shard))
    except BaseException as exc:  # report and re-raise: the parent names the failing worker
        import traceback  # lazy: traceback only here

        queue.put(WorkerDone(shard, error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
        raise


def collect(out: str | os.PathLike, cfg: CollectConfig) -> dict:
    """Record cfg.episodes expert episodes (seeds cfg.seed + i) into a new dataset at `out`."""
    out = Path(out)
    _check_new_output(out, cfg.task)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.collect.", dir=out.parent))
    seeds = [cfg.seed + i for i in range(cfg.episodes)]
    workers = min(cfg.workers, len(seeds))
    # contiguous: merge keeps seed order
    blocks = [[int(s) for s in b] for b in np.array_split(np.asarray(seeds), workers)]
    shards = [str(tmp / f"shard_{k:03d}") for k in range(workers)]
    t0 = time.time()
    try:
        run = _run_in_process if workers == 1 else _run_in_processes
        reports = {r.seed: r for r in run(cfg, blocks, shards)}
        _assemble(shards, tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    summary = _summary(cfg, reports, workers, time.time() - t0, out)
    if summary["failed_seeds"]:
        logger.warning(
            "%s: expert failed on seeds %s (%s)", cfg.task, summary["failed_seeds"],
            "kept" if cfg.keep_failed else "dropped",
        )
    return summary


def describe_summary(summary: dict, out) -> str:
    """The lines `omega0 sim collect` prints of a collect() summary."""
    text = (f"{summary['task']}: {summary['kept']} episodes kept of {summary['attempted']} "
            f"({summary['succeeded']} expert successes, {summary['dropped']} dropped) -> {out}  "
            f"[{summary['seconds_per_episode']:.2f} s/episode wall, {summary['recording_seconds_per_episode']:.2f} s "
            "recording]")
    if "replay_success_rate" in summary:
        text += (f"\n  expert success through the latent controller {100 * summary['success_rate']:.0f}%; "
                 f"open-loop replay of the recorded latents {100 * summary['replay_success_rate']:.0f}% "
                 f"({summary['replay_matches_expert']}/{summary['attempted']} replays latch the same stages)")
    return text


def _check_new_output(out: Path, task: str) -> None:
    if out.exists():
        raise FileExistsError(f"collect: output {out} already exists")
    if task not in TASKS:
        import difflib  # lazy: difflib only here

        close = difflib.get_close_matches(task, TASKS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise KeyError(f"collect: unknown task {task!r}{hint}; known: {sorted(TASKS)}")


def _run_in_process(cfg: CollectConfig, blocks: list[list[int]], shards: list[str]) -> list[EpisodeReport]:
    """One worker, run here (no renderer contention); the progress bar advances per episode."""
    queue = _ListQueue()
    with tqdm(total=len(blocks[0]), desc=f"collect {cfg.task}", disable=not cfg.progress) as bar:
        queue.on_put = lambda msg: (bar.update(1) if isinstance(msg, EpisodeReport) else None)
        _worker(cfg, blocks[0], shards[0], queue)
    return [m for m in queue.items if isinstance(m, EpisodeReport)]


def _run_in_processes(cfg: CollectConfig, blocks: list[list[int]], shards: list[str]) -> list[EpisodeReport]:
    """One spawned process per block; a failing worker stops them all."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(cfg, b, s, queue), daemon=True)
             for b, s in zip(blocks, shards, strict=True)]
    for p in procs:
        p.start()
    reports, done = [], 0
    total = sum(len(b) for b in blocks)
    with tqdm(total=total, desc=f"collect {cfg.task} ({len(procs)} workers)", disable=not cfg.progress) as bar:
        while done < len(procs):
            msg = queue.get()
            if isinstance(msg, EpisodeReport):
                reports.append(msg)
                bar.update(1)
            elif msg.error is not None:
                for p in procs:
                    p.terminate()
                raise RuntimeError(f"collect worker for {msg.shard} failed: {msg.error}")
            else:
                done += 1
    for p in procs:
        p.join()
    return reports


def _assemble(shards: list[str], tmp: Path, out: Path) -> None:
    """Move the shards' episodes to `out` in shard (seed) order; nothing is written if none was kept."""
    kept_shards = [s for s in shards if Path(s).exists()]
    if len(kept_shards) == 1:  # nothing to merge: the shard is the dataset
        os.replace(kept_shards[0], out)
    elif kept_shards:
        final = tmp / "dataset"
        merge_datasets(final, kept_shards, progress=False)
        os.replace(final, out)


def _summary(cfg: CollectConfig, reports: dict[int, EpisodeReport], workers: int, elapsed: float, out: Path) -> dict:
    attempted = cfg.episodes
    succeeded = sum(1 for r in reports.values() if r.success)
    kept = sum(1 for r in reports.values() if r.kept)
    summary = {
        "task": cfg.task,
        "attempted": attempted,
        "succeeded": succeeded,
        "success_rate": succeeded / attempted,
        "kept": kept,
        "dropped": attempted - kept,
        "failed_seeds": sorted(s for s, r in reports.items() if not r.success),
        "frames": int(sum(r.frames for r in reports.values() if r.kept)),
        "seconds": round(elapsed, 2),
        "seconds_per_episode": elapsed / attempted,
        "recording_seconds_per_episode": float(np.mean([r.seconds for r in reports.values()])),
        "workers": workers,
        "out": str(out) if kept else None,
    }
    replays = [r for r in reports.values() if r.replay_stages is not None]
    if replays:
        summary["replay_succeeded"] = sum(1 for r in replays if r.replay_stages and all(r.replay_stages))
        summary["replay_success_rate"] = summary["replay_succeeded"] / len(replays)
        summary["replay_matches_expert"] = sum(1 for r in replays if r.replay_stages == list(r.stages))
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
