"""Interactive data from the privileged expert: DAgger rounds (`omega0 sim collect --dagger CHECKPOINT`).

This is a TAKEOVER variant of DAgger, not the textbook one. Each episode the policy (an
Omega0Policy checkpoint, driven by the same runtime executor and settings as
`omega0 eval rollout --policy checkpoint`: omega0.eval.rollout.checkpoint_driver, simulated delay 0,
the checkpoint's own sampling temperature, seeded by the episode's seed, so an episode depends on the
checkpoint and the seed only) drives from the reset; at a takeover step t drawn per episode (uniform
in --takeover-range) the task's scripted expert is built from the world as the policy left it
(ScriptedExpert with takeover=True: it re-plans from the current state and skips what is done) and
finishes the episode. The frames from t on are recorded with the expert's labels, exactly what
`omega0 sim collect` records (the clean expert latent and hand command; with --action-noise the
EXECUTED latent gets DART noise), through the same writer, so the dataset validates, merges and
trains like any other. The frames before t (the policy's) are not recorded: the expert labels the
states from the takeover on, not every state the policy visited.

Why not label every visited state: the experts are scripts (waypoints re-planned at a takeover),
not feedback policies. An expert built at a state starts with its take-over transition (stop,
square the feet, stand up, bring the arms down) before it acts on the task, so "its first action
from that state" would label every policy state with "stop and settle", and labelling it with
anything more (the expert's action some steps into its re-plan) would not be the action at that
state. From the takeover on, the expert's actions are the actions that state sequence was driven
by, which is what a demonstration is; the states it starts from are the policy's (where the policy
stalls or drifts, e.g. 16-29 cm short of the grasp stance), which is what DAgger adds.

With --beta B an episode is, with probability B, a plain expert episode from the reset instead
(the mix of the textbook's beta-schedule). Episodes the expert fails are dropped (kept with
--keep-failed), as `sim collect` does; an episode the policy solves before the takeover has nothing
to label and is not recorded. The coin, the takeover step (seeded by the episode's seed) and the
policy are deterministic, so a round is reproducible.

Layering: this module drives a policy, so it lives in eval (sim knows no policy); `omega0 sim
collect --dagger` imports it lazily.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from omega0.data.keys import STATE, VIEW_KEYS
from omega0.eval.rollout import checkpoint_driver, load_checkpoint_policy, run_checkpoint
from omega0.sim.collect import (
    CollectConfig,
    Episode,
    _assemble,
    _base_step_error,
    _check_new_output,
    _close,
    _writer_create,
    episode_to_record,
    load_codec,
    make_env,
    run_expert_episode,
)
from omega0.sim.controller import proprio_to_frame
from omega0.sim.episode import ExpertDriver, run_episode
from omega0.sim.experts import takeover_tasks
from omega0.training.checkpoint import check_sim_latent_space

logger = logging.getLogger(__name__)

# Steps (30 Hz). The shipped policy walks to the table within ~80-100 steps, stands there 16-29 cm short
# of the expert's grasp stance until ~160-200 and then side-steps toward the basket without the apple
# (measured on seeds 24000-24001): the range covers the end of the approach, the stall and the drift.
TAKEOVER_RANGE = (60, 240)


@dataclass(frozen=True)
class DaggerConfig:
    """One DAgger round: `collect` is the `sim collect` run (task, episodes, seeds, noise, ...)."""

    collect: CollectConfig
    checkpoint: str
    beta: float = 0.0  # probability that an episode is a plain expert episode
    takeover_range: tuple[int, int] = TAKEOVER_RANGE  # takeover step ~ U{lo..hi}
    execute: int | None = None  # executor settings, as `eval rollout --policy checkpoint` (its defaults)
    delay: int = 0
    noise_scale: float | None = None
    policy_alone: bool = False  # also run each seed's policy for the whole episode (did it solve it alone?)

    def __post_init__(self) -> None:
        if not 0.0 <= self.beta <= 1.0:
            raise ValueError(f"dagger: --beta must be in [0, 1], got {self.beta}")
        lo, hi = self.takeover_range
        if not 0 <= lo <= hi:
            raise ValueError(f"dagger: --takeover-range must be 0 <= LO <= HI, got {lo},{hi}")
        if self.collect.task not in takeover_tasks():
            raise ValueError(f"dagger: the {self.collect.task!r} expert cannot take over mid-episode yet, so "
                             f"--dagger does not support task {self.collect.task!r} (tasks it supports: "
                             f"{', '.join(takeover_tasks())})")


@dataclass(frozen=True)
class DaggerEpisodeReport:
    """One episode of a round (crosses process boundaries)."""

    seed: int
    mode: str  # "takeover" (policy, then the expert) or "expert" (a plain expert episode, --beta)
    takeover_step: int | None  # the step the expert took over at (None: it never did)
    planned_takeover: int | None  # the step drawn
    policy_stages: list[int] | None  # stages the policy latched before the takeover
    policy_solved: bool  # the policy latched every stage before the takeover
    stages: list[int]  # at the episode's end
    success: bool  # every stage latched at the end
    expert_success: bool  # the expert took over (or ran the episode) and it ended in success
    kept: bool
    frames: int  # recorded (the expert's)
    seconds: float
    failure: str | None = None  # why the expert's script gave up
    stopped: str | None = None  # the runtime's safety stop of the policy, if any (the expert took over there)
    policy_alone_stages: list[int] | None = None  # --policy-alone: the policy's whole episode


def plan_episode(seed: int, beta: float, takeover_range: tuple[int, int]) -> tuple[str, int | None]:
    """(mode, takeover step) of the episode on `seed`: deterministic in the seed."""
    rng = np.random.default_rng([seed, 29])
    expert = bool(rng.random() < beta)
    step = int(rng.integers(takeover_range[0], takeover_range[1] + 1))
    return ("expert", None) if expert else ("takeover", step)


def run_takeover_episode(env, seed: int, codec, policy, takeover_step: int, *, action_noise: float = 0.0,
                         stance_jitter: float = 0.0, max_steps: int | None = None, execute: int | None = None,
                         delay: int = 0, noise_scale: float | None = None, record_images: bool = True):
    """The policy drives from the reset of `seed` for `takeover_step` steps (or until the runtime
    stops it), then the task expert takes over from that state and finishes the episode.

    Returns (Episode of the frames from the takeover on, with the expert's recorded actions, or None
    when the expert never took over; info dict: takeover_step, policy_stages, policy_solved, stages,
    failure, stopped).
    """
    stops: list[str] = []
    policy_act, close = checkpoint_driver(policy, seed, execute, delay, noise_scale, stops)
    expert = ExpertDriver(env, seed, codec, action_noise=action_noise, stance_jitter=stance_jitter, takeover=True)
    rec = _Takeover(env, policy_act, expert, takeover_step, record_images)
    try:
        run = run_episode(env, seed, rec.act, max_steps, after_step=rec.after_step)
    finally:
        close()
    took_over = rec.takeover is not None
    info = {
        "takeover_step": rec.takeover,
        "policy_stages": rec.policy_stages if took_over else list(run.stages),
        "policy_solved": (not took_over) and run.success,
        "stages": list(run.stages),
        "failure": expert.failure,
        "stopped": stops[0] if stops else None,
    }
    if not took_over or not expert.decided:
        return None, info
    return rec.episode(env, seed, run), info


class _Takeover:
    """The driver of a takeover episode: the policy until `takeover_step` (or a safety stop), then the
    expert, whose frames (the observation before each of its actions, and what the world did) it records."""

    def __init__(self, env, policy_act, expert, takeover_step: int, record_images: bool) -> None:
        self.env, self.policy_act, self.expert, self.takeover_step = env, policy_act, expert, takeover_step
        self.t, self.takeover, self.policy_stages, self.expert_step = 0, None, None, False
        self.states: list[np.ndarray] = []
        self.achieved: list[np.ndarray] = []
        self.base_err: list[float] = []
        self.pose_before: list = []
        self.frames: dict[str, list[np.ndarray]] = {k: [] for k in VIEW_KEYS} if record_images else {}

    def act(self, obs):
        if self.takeover is None:
            if self.t < self.takeover_step:
                action = self.policy_act(obs)
                if action is not None:
                    self.t += 1
                    return action
            self.takeover = self.t  # the step cap, or a safety stop: the expert takes over here
            self.policy_stages = list(self.env.info()["stages"])
        action = self.expert(obs)
        self.expert_step = action is not None
        if action is not None:  # frame t: the observation before action t
            self.states.append(np.asarray(obs[STATE], dtype=np.float32))
            for k in self.frames:
                self.frames[k].append(obs[k])
            self.pose_before[:] = self.env.world.base_pose()[:3]
        return action

    def after_step(self, obs) -> None:
        if not self.expert_step:
            return
        env = self.env
        proprio = np.asarray(env.world.proprio(), dtype=np.float32)
        self.achieved.append(proprio_to_frame(torch.as_tensor(proprio)).numpy())
        self.base_err.append(_base_step_error(self.pose_before, self.expert.decided[-1].window[0],
                                              env.world.base_pose(), 1.0 / env.fps))

    def episode(self, env, seed: int, run) -> Episode:
        """The frames from the takeover on, with the expert's recorded actions."""
        decided = self.expert.decided
        return Episode(
            task=env.task.name, seed=seed, instruction=str(env.instruction), stages=run.stages,
            stage_names=list(env.task.stages), actions=np.stack([d.action for d in decided]),
            states=np.stack(self.states), references=np.stack([d.window[0] for d in decided]),
            achieved=np.stack(self.achieved), base_step_err=np.asarray(self.base_err),
            images={k: np.stack(v) for k, v in self.frames.items()}, failure=self.expert.failure,
            windows=np.stack([d.window for d in decided]).astype(np.float32),
            proprios=np.stack([d.proprio for d in decided]).astype(np.float32),
        )


def policy_alone(env, seed: int, policy, *, execute: int | None = None, delay: int = 0,
                 noise_scale: float | None = None) -> list[int]:
    """The policy's whole episode on `seed` (what `eval rollout --policy checkpoint` runs); its stages."""
    stages, _ = run_checkpoint(env, seed, policy, env.max_steps, None, execute, delay, noise_scale)
    return list(stages)


# ------------------------------------------------------------------------------ a round
def _worker(job: tuple[DaggerConfig, list[int], str]) -> list[DaggerEpisodeReport]:
    """Run the episodes of `seeds` into the dataset `shard`; one report per episode."""
    cfg, seeds, shard = job
    os.environ.setdefault("MUJOCO_GL", "egl")

    torch.set_num_threads(1)
    c = cfg.collect
    codec = load_codec(c.controller_dir)
    policy = load_checkpoint_policy(cfg.checkpoint)
    # Images only where the policy reads them, and for the recorded frames (lazy images: the same pixels).
    env = make_env(c.task, codec=codec, max_steps=c.max_steps, render=True, lazy_images=True)
    writer, reports = None, []
    try:
        for seed in seeds:
            t0 = time.time()
            mode, step = plan_episode(seed, cfg.beta, cfg.takeover_range)
            if mode == "expert":
                ep = run_expert_episode(env, seed, codec, max_steps=c.max_steps, action_noise=c.action_noise,
                                        stance_jitter=c.stance_jitter)
                info = {"takeover_step": None, "policy_stages": None, "policy_solved": False,
                        "stages": list(ep.stages), "failure": ep.failure, "stopped": None}
                expert_success = ep.success
            else:
                ep, info = run_takeover_episode(
                    env, seed, codec, policy, step, action_noise=c.action_noise, stance_jitter=c.stance_jitter,
                    max_steps=c.max_steps, execute=cfg.execute, delay=cfg.delay, noise_scale=cfg.noise_scale)
                expert_success = ep is not None and ep.success
            kept = ep is not None and (expert_success or c.keep_failed)
            if kept:
                if writer is None:
                    writer = _writer_create(Path(shard), c.image_size)
                writer.add_episode(episode_to_record(ep))
            alone = None
            if cfg.policy_alone and mode == "takeover":
                alone = policy_alone(env, seed, policy, execute=cfg.execute, delay=cfg.delay,
                                     noise_scale=cfg.noise_scale)
            stages = info["stages"]
            reports.append(DaggerEpisodeReport(
                seed=seed, mode=mode, takeover_step=info["takeover_step"], planned_takeover=step,
                policy_stages=info["policy_stages"], policy_solved=bool(info["policy_solved"]), stages=stages,
                success=bool(stages) and all(stages), expert_success=bool(expert_success), kept=kept,
                frames=ep.length if kept else 0, seconds=round(time.time() - t0, 2), failure=info["failure"],
                stopped=info["stopped"], policy_alone_stages=alone))
            logger.info("dagger %s seed %d: %s", c.task, seed, reports[-1])
    finally:
        if writer is not None:
            writer.close()
        _close(env)
    return reports


def collect_dagger(out: str | os.PathLike, cfg: DaggerConfig) -> dict:
    """One DAgger round of cfg.collect.episodes episodes (seeds seed + i) into a new dataset at `out`;
    returns the round's report (see `summary`)."""
    c = cfg.collect
    out = Path(out)
    _check_new_output(out, c.task)
    check_sim_latent_space(cfg.checkpoint, c.controller_dir, "sim collect --dagger")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.dagger.", dir=out.parent))
    seeds = [c.seed + i for i in range(c.episodes)]
    workers = min(c.workers, len(seeds))
    blocks = [[int(s) for s in b] for b in np.array_split(np.asarray(seeds), workers)]
    jobs = [(cfg, b, str(tmp / f"shard_{k:03d}")) for k, b in enumerate(blocks)]
    t0 = time.time()
    reports: list[DaggerEpisodeReport] = []
    try:
        with tqdm(total=len(jobs), desc=f"dagger {c.task} (blocks)", disable=not c.progress) as bar:
            if workers == 1:
                reports = _worker(jobs[0])
                bar.update(1)
            else:
                with mp.get_context("spawn").Pool(workers) as pool:
                    for r in pool.imap(_worker, jobs):
                        reports.extend(r)
                        bar.update(1)
        _assemble([j[2] for j in jobs], tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary(cfg, sorted(reports, key=lambda r: r.seed), time.time() - t0, out)


def _rate(n: int, d: int) -> float | None:
    return n / d if d else None


def summary(cfg: DaggerConfig, reports: list[DaggerEpisodeReport], seconds: float, out: Path) -> dict:
    """The round's report: the policy's own success before the takeover, the takeover steps, the
    expert's success after it, the plain expert episodes (--beta), what was kept."""
    c = cfg.collect
    tk = [r for r in reports if r.mode == "takeover"]
    took = [r for r in tk if r.takeover_step is not None]
    ex = [r for r in reports if r.mode == "expert"]
    kept = [r for r in reports if r.kept]
    n_stages = len(reports[0].stages) if reports else 0
    s = {
        "task": c.task,
        "mode": "dagger-takeover",
        "checkpoint": str(cfg.checkpoint),
        "beta": cfg.beta,
        "takeover_range": list(cfg.takeover_range),
        "action_noise": c.action_noise,
        "seed": c.seed,
        "attempted": len(reports),
        "policy_episodes": len(tk),
        "policy_solved_before_takeover": sum(r.policy_solved for r in tk),
        "policy_success_rate_before_takeover": _rate(sum(r.policy_solved for r in tk), len(tk)),
        "policy_stages_before_takeover": [sum(r.policy_stages[i] for r in tk if r.policy_stages)
                                          for i in range(n_stages)],
        "policy_stopped": sum(r.stopped is not None for r in tk),
        "takeovers": len(took),
        "takeover_steps": [r.takeover_step for r in took],
        "expert_succeeded_after_takeover": sum(r.expert_success for r in took),
        "expert_success_rate_after_takeover": _rate(sum(r.expert_success for r in took), len(took)),
        "expert_episodes": len(ex),
        "expert_episodes_succeeded": sum(r.expert_success for r in ex),
        "kept": len(kept),
        "kept_takeover": sum(r.kept for r in took),
        "kept_expert": sum(r.kept for r in ex),
        "dropped": len(reports) - len(kept),
        "failed_seeds": [r.seed for r in reports if not r.expert_success and not r.policy_solved],
        "frames": int(sum(r.frames for r in kept)),
        "seconds": round(seconds, 2),
        "seconds_per_episode": seconds / max(len(reports), 1),
        "workers": min(c.workers, max(len(reports), 1)),
        "out": str(out) if kept else None,
    }
    if cfg.policy_alone:
        alone = [r for r in tk if r.policy_alone_stages is not None]
        solved = sum(bool(r.policy_alone_stages) and all(r.policy_alone_stages) for r in alone)
        s["policy_alone_succeeded"] = solved
        s["policy_alone_success_rate"] = _rate(solved, len(alone))
    s["episodes"] = [{"seed": r.seed, "mode": r.mode, "takeover": r.takeover_step, "policy_stages": r.policy_stages,
                      "stages": r.stages, "expert_success": r.expert_success, "kept": r.kept, "frames": r.frames,
                      **({"failure": r.failure} if r.failure else {}), **({"stopped": r.stopped} if r.stopped else {}),
                      **({"policy_alone_stages": r.policy_alone_stages} if r.policy_alone_stages is not None else {})}
                     for r in reports]
    return s


__all__ = ["DaggerConfig", "DaggerEpisodeReport", "TAKEOVER_RANGE", "collect_dagger", "plan_episode", "policy_alone",
           "run_takeover_episode", "summary"]
