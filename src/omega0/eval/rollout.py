"""Closed-loop rollouts in the simulated household (`omega0 eval rollout`).

Policies:
- ``expert``: the task's privileged expert, its reference going encoder -> latent ->
  decoder -> robot each step (what `omega0 sim collect` records);
- ``replay``: the expert runs on the trial's seed through the codec and its [latent, hand]
  actions are recorded; the env is reset to the same seed and driven open-loop by those
  actions alone (does the latent carry the task?);
- ``checkpoint``: an Omega0Policy checkpoint (``--checkpoint DIR``; default the shipped one,
  omega0/sim/assets/policy) driven by the runtime's RecedingHorizonExecutor
  (omega0.runtime.executor), which returns unnormalized actions. Its latency is simulated:
  ``--delay N`` control steps (default 0), whatever inference really takes, so a rollout
  depends only on the checkpoint, the seed and the settings, not on the machine's load;
- ``remote``: a policy served by any process speaking omega0's policy protocol (``--url
  ws://HOST:PORT``; docs/protocol.md), e.g. `omega0 serve policy` or scripts/example_policy_server.py,
  under the same executor, here: the executor normalizes each state and denormalizes each
  command with the server's advertised norm stats, the server only samples chunks ("infer"), and
  the latency is simulated as for a checkpoint, so the network's speed never enters a rollout.
  A served omega0 checkpoint gives the same trials as ``--policy checkpoint`` of it. The start
  noise is the executor's (seeded) when ``--noise-scale`` is given or the server advertises a
  "sample_noise_scale"; otherwise the server samples its own. An API key comes from $OMEGA0_API_KEY.

Trial i of every task uses seed S+i, so every policy sees the same layouts. Results are
scored by omega0.eval.metrics (the code `omega0 eval score` uses); with --out the per-trial
CSV (task,trial,stage,completed), report.json, the bar charts and markdown table, and an MP4
of trial 0 of each task (ego | exo | exo depth) are written.

A trial that did not measure the policy's skill (the runtime's safety guard stopped it, e.g. on
non-finite actions from a checkpoint with NaN weights, or the trial crashed) is never reported as
an ordinary failure: it is listed per trial in `trial_status.csv` (task,trial,status,reason; the
scoring CSV keeps its contract), in report.json (`stopped_trials`, and `stopped` per task) and in
report.md, and `omega0 eval rollout` exits 1 unless `--allow-stops` is given.
"""

from __future__ import annotations

import csv
import io
import logging
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from omega0.data.keys import VIEW_KEYS
from omega0.embodiment import ACTION_DIM
from omega0.eval.metrics import TrialResult, score_trials, write_trials_csv
from omega0.eval.report import write_report
from omega0.fileio import atomic_write_text
from omega0.models import Omega0Policy
from omega0.models.diffusion import check_noise_scale
from omega0.runtime.client import PolicyClient, RemotePolicy
from omega0.runtime.executor import ExecutorConfig, RecedingHorizonExecutor
from omega0.runtime.safety import SafetyStop
from omega0.training.checkpoint import check_sim_latent_space, resolve_checkpoint

logger = logging.getLogger(__name__)
# Headless rendering (software EGL) unless the user chose a backend; must precede `import mujoco`.
os.environ.setdefault("MUJOCO_GL", "egl")

POLICIES = ("expert", "replay", "checkpoint", "remote")
API_KEY_ENV = "OMEGA0_API_KEY"  # the key a remote policy server asks for (as `omega0 serve policy`)
MAX_TRIALS = 100_000  # per task (each is a simulated episode: more is a typo, never a plan)
MAX_DELAY = 1000  # simulated inference latency, control steps


@dataclass(frozen=True)
class RolloutConfig:
    """One `omega0 eval rollout` run."""

    policy: str
    tasks: tuple[str, ...]
    trials: int = 10
    seed: int = 0
    checkpoint: str | None = None
    out: str | None = None
    max_steps: int | None = None
    controller_dir: str | None = None
    video: bool = True
    execute: int | None = None  # executor's K (default: the executor's own)
    delay: int = 0  # simulated inference latency in control steps (ExecutorConfig.simulated_delay)
    noise_scale: float | None = None  # sampling temperature (ExecutorConfig.noise_scale; None: the policy's)
    workers: int = 1  # parallel processes (trials are split among them)
    url: str | None = None  # the policy server of --policy remote (ws:// or wss://)

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"rollout: --policy must be one of {POLICIES}, got {self.policy!r}")
        if self.policy == "checkpoint" and not self.checkpoint:
            raise ValueError("rollout: --policy checkpoint needs --checkpoint DIR")
        if self.policy == "remote" and not (isinstance(self.url, str) and self.url.startswith(("ws://", "wss://"))):
            raise ValueError(f"rollout: --policy remote needs --url ws://HOST:PORT (or wss://), got {self.url!r}")
        if self.policy != "remote" and self.url is not None:
            raise ValueError("rollout: --url is for --policy remote")
        if not self.tasks:
            raise ValueError("rollout: no tasks given")
        if len(set(self.tasks)) != len(self.tasks):
            dup = sorted({t for t in self.tasks if self.tasks.count(t) > 1})
            raise ValueError(f"rollout: tasks {dup} given more than once (each would run its trials again)")
        if not 1 <= self.trials <= MAX_TRIALS:
            raise ValueError(f"rollout: --trials must be in [1, {MAX_TRIALS}], got {self.trials}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"rollout: --max-steps must be >= 1, got {self.max_steps}")
        if not 0 <= self.delay <= MAX_DELAY:
            raise ValueError(f"rollout: --delay must be in [0, {MAX_DELAY}] control steps, got {self.delay}")
        if self.noise_scale is not None:
            check_noise_scale(self.noise_scale, "rollout: --noise-scale")
        if not 1 <= self.workers <= 256:
            raise ValueError(f"rollout: --workers must be in [1, 256], got {self.workers}")
        if self.execute is not None and self.execute < 1:
            raise ValueError(f"rollout: --execute must be >= 1, got {self.execute}")


def parse_tasks(spec: str) -> tuple[str, ...]:
    """'all' or comma-separated task names -> the names, each checked against the registry."""
    from omega0.sim.tasks import TASKS  # lazy: the simulator needs the sim extra

    names = sorted(TASKS) if spec.strip() == "all" else [t.strip() for t in spec.split(",") if t.strip()]
    dup = sorted({t for t in names if names.count(t) > 1})
    if dup:
        raise ValueError(f"tasks {dup} given more than once in --tasks (each would run its trials again)")
    for t in names:
        if t not in TASKS:
            import difflib  # lazy: difflib only here

            close = difflib.get_close_matches(t, TASKS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise KeyError(f"unknown task {t!r}{hint}; known: {sorted(TASKS)}")
    return tuple(names)


# ------------------------------------------------------------------------------ policies
def _frame_recorder(frames: list | None):
    """An `observe` for run_episode that appends each observation's video frame to `frames`."""
    if frames is None:
        return None
    from omega0.sim.env import video_frame  # lazy: the simulator needs the sim extra

    return lambda obs: frames.append(video_frame(obs))


def run_expert(env, seed: int, codec, limit: int, frames: list | None):
    """Expert through the codec (as `omega0 sim collect` records it); returns (stages, steps, actions (T, 66))."""
    from omega0.sim.episode import ExpertDriver, run_episode  # lazy: the simulator needs the sim extra

    driver = ExpertDriver(env, seed, codec)
    run = run_episode(env, seed, driver, limit, observe=_frame_recorder(frames))
    return run.stages, run.steps, driver.actions()


def run_replay(env, seed: int, actions: np.ndarray, limit: int, frames: list | None):
    """Open-loop: the recorded [latent, hand] actions alone, from the same seed."""
    from omega0.sim.episode import replay  # lazy: the simulator needs the sim extra

    run = replay(env, seed, actions, limit, observe=_frame_recorder(frames))
    return run.stages, run.steps


def load_checkpoint_policy(directory: str):
    """The policy in `directory`: a checkpoint, or a run directory (its latest checkpoint)."""
    policy = Omega0Policy.from_pretrained(resolve_checkpoint(directory))
    policy.eval()
    return policy


def checkpoint_driver(policy, seed: int, execute: int | None = None, delay: int | None = 0,
                      noise_scale: float | None = None, stops: list | None = None, horizon: int | None = None):
    """The policy as an `act(obs)` for `run_episode`, through the runtime's receding-horizon
    executor (never a second executor here); returns (act, close).

    `delay` is the simulated inference latency in control steps (ExecutorConfig.simulated_delay);
    None measures wall-clock latency as on the robot, which makes the rollout depend on load.
    `noise_scale` is the sampling temperature (ExecutorConfig.noise_scale). The executor is reset
    with the task on the first observation; a `SafetyStop` ends the trial where it is (None),
    its reason appended to `stops`. `horizon`: the policy's chunk length when it is not the
    executor's default 25 (a remote policy's advertised "horizon"); K, the prefix and the overlap
    are then capped to fit it.
    """
    shape: dict = {} if execute is None else {"execute": execute}
    if horizon is not None and horizon != ExecutorConfig.horizon:
        k = min(execute if execute is not None else ExecutorConfig.execute, horizon)
        shape = {"horizon": horizon, "execute": k, "max_prefix": min(ExecutorConfig.max_prefix, horizon - k),
                 "overlap": min(ExecutorConfig.overlap, horizon - k)}
    cfg = ExecutorConfig(simulated_delay=delay, noise_scale=noise_scale, **shape)
    executor = RecedingHorizonExecutor(policy, config=cfg, seed=seed)
    state = {"reset": False}

    def act(obs):
        if not state["reset"]:
            executor.reset(obs["task"])
            state["reset"] = True
        try:
            return executor.act(obs)
        except SafetyStop as exc:  # the runtime refused to go on: the trial ends where it is
            logger.warning("trial seed %d stopped by the runtime's safety guard: %s", seed, exc)
            if stops is not None:
                stops.append(f"safety stop: {exc}")
            return None

    return act, executor.close


def run_checkpoint(env, seed: int, policy, limit: int, frames: list | None, execute: int | None,
                   delay: int | None = 0, noise_scale: float | None = None, stops: list | None = None,
                   horizon: int | None = None):
    """One trial of the policy (see `checkpoint_driver`); (stages, steps). A safety stop's reason
    is appended to `stops`."""
    from omega0.sim.episode import run_episode  # lazy: the simulator needs the sim extra

    act, close = checkpoint_driver(policy, seed, execute, delay, noise_scale, stops, horizon)
    try:
        run = run_episode(env, seed, act, limit, observe=_frame_recorder(frames))
    finally:
        close()
    return run.stages, run.steps


# ------------------------------------------------------------------------------- running
_LOADED: dict = {}  # this process's (codec, policy) of the last job, reused by the next one with the same config


def connect_remote(url: str, noise_scale: float | None = None):
    """A `RemotePolicy` over a connection to the policy server at `url`, its metadata checked
    against the simulator (see `check_remote_metadata`). The executor's seeded noise is sent
    when `noise_scale` is given or the server advertises "sample_noise_scale"; else the server
    samples its own start noise."""
    client = PolicyClient(url, api_key=os.environ.get(API_KEY_ENV, "").strip() or None)
    try:
        check_remote_metadata(client.metadata, url)
        send_noise = noise_scale is not None or "sample_noise_scale" in client.metadata
        return RemotePolicy(client, send_noise=send_noise)
    except BaseException:
        client.close()
        raise


def check_remote_metadata(meta: dict, url: str) -> None:
    """Refuse a server whose policy cannot drive the simulated G1 (ValueError naming the field)."""
    from omega0.sim.env import EnvConfig  # lazy: the simulator needs the sim extra

    env = EnvConfig()
    want = {"embodiment": "g1_dex3", "action_dim": ACTION_DIM, "state_dim": 49}
    for field_name, value in want.items():
        if meta.get(field_name) != value:
            raise ValueError(f"policy server {url}: metadata {field_name!r} is {meta.get(field_name)!r}; the "
                             f"simulator needs {value!r}")
    fps = meta.get("fps")
    if not isinstance(fps, (int, float)) or abs(float(fps) - env.fps) > 1e-6:
        raise ValueError(f"policy server {url}: metadata 'fps' is {fps!r}; the simulator runs at {env.fps} Hz")
    horizon = meta.get("horizon")
    if isinstance(horizon, bool) or not isinstance(horizon, int) or not 1 <= horizon <= 10_000:
        raise ValueError(f"policy server {url}: metadata 'horizon' must be an integer in [1, 10000], got {horizon!r}")
    views = meta.get("views")
    if not isinstance(views, list) or not set(views) <= set(VIEW_KEYS):
        raise ValueError(f"policy server {url}: metadata 'views' must be a list of {list(VIEW_KEYS)}, got {views!r}")
    size = meta.get("image_size")
    if size is not None and list(size) != list(env.world.render_size):
        raise ValueError(f"policy server {url}: metadata 'image_size' is {size!r}; the simulator renders "
                         f"{list(env.world.render_size)}")


def _release(loaded: dict) -> None:
    """Forget the loaded (codec, policy) pairs, closing a remote policy's connection."""
    for _, policy in loaded.values():
        client = getattr(policy, "client", None)
        if client is not None:
            try:
                client.close()
            except Exception:  # a connection already gone
                logger.debug("closing the policy server connection failed", exc_info=True)
    loaded.clear()


def _codec_and_policy(cfg: RolloutConfig):
    from omega0.sim.collect import load_codec  # lazy: the simulator needs the sim extra

    source = {"checkpoint": cfg.checkpoint, "remote": cfg.url}.get(cfg.policy)
    key = (cfg.controller_dir, cfg.policy, source, cfg.noise_scale if cfg.policy == "remote" else None)
    if key not in _LOADED:
        if cfg.policy == "checkpoint":  # its latents must be this codec's (a SONIC checkpoint is refused)
            check_sim_latent_space(cfg.checkpoint, cfg.controller_dir, "eval rollout")
        _release(_LOADED)
        policy = None
        if cfg.policy == "checkpoint":
            policy = load_checkpoint_policy(cfg.checkpoint)
        elif cfg.policy == "remote":
            policy = connect_remote(cfg.url, cfg.noise_scale)
        _LOADED[key] = (load_codec(cfg.controller_dir), policy)
    return _LOADED[key]


def _transport_errors(cfg: RolloutConfig) -> tuple[type[BaseException], ...]:
    """What a lost or silent policy server raises (a remote policy's trial then crashed)."""
    if cfg.policy != "remote":
        return ()
    from websockets.exceptions import WebSocketException  # lazy: the network stack only for the server and client

    return (OSError, WebSocketException)


def _filmed(cfg: RolloutConfig, trial: int) -> bool:
    """Whether a trial is recorded as the task's MP4 (trial 0, with --out and video on)."""
    return bool(cfg.video and cfg.out) and trial == 0


def _run_job(job: tuple[RolloutConfig, str, list[int]]) -> list[dict]:
    """Run some trials of one task (in this process); one record per trial."""
    cfg, task, trials = job
    import torch  # lazy: torch only where tensors are needed

    from omega0.sim.collect import make_env  # lazy: the simulator needs the sim extra
    from omega0.sim.tasks import make_task  # lazy: the simulator needs the sim extra

    torch.set_num_threads(1)
    codec, policy = _codec_and_policy(cfg)
    # Images are rendered only where a policy or a video needs them (a second env for the video trial);
    # for a policy, only the views it reads at the steps it reads them (lazy images, the same pixels).
    # the state the policy reads: g1_dex3's, or the perception oracle's (g1_dex3_oracle: object positions too)
    emb = getattr(getattr(policy, "embodiment", None), "name", None) or "g1_dex3"
    fast_env = make_env(task, codec=codec, max_steps=cfg.max_steps, render=cfg.policy in ("checkpoint", "remote"),
                        lazy_images=True, embodiment=emb)
    want_video = any(_filmed(cfg, i) for i in trials)
    video_env = (make_env(task, codec=codec, max_steps=cfg.max_steps, render=True, embodiment=emb)
                 if want_video else None)
    records = []
    try:
        for i in trials:
            seed = cfg.seed + i
            frames = [] if _filmed(cfg, i) else None
            env = video_env if frames is not None else fast_env
            limit = env.max_steps
            t0 = time.time()
            rec = {"task": task, "trial": i, "expert_stages": None, "video": None, "stopped": None}
            stops: list[str] = []
            if cfg.policy == "expert":
                stages, steps, _ = run_expert(env, seed, codec, limit, frames)
            elif cfg.policy == "replay":
                rec["expert_stages"], _, actions = run_expert(env, seed, codec, limit, None)
                stages, steps = run_replay(env, seed, actions, limit, frames)
            else:
                horizon = policy.metadata["horizon"] if cfg.policy == "remote" else None
                try:
                    stages, steps = run_checkpoint(env, seed, policy, limit, frames, cfg.execute, cfg.delay,
                                                  cfg.noise_scale, stops, horizon)
                except (RuntimeError, ValueError, FloatingPointError, *_transport_errors(cfg)) as exc:
                    # a crashed trial is no failure (a remote policy: an error reply, a lost connection)
                    logger.exception("task %s trial %d crashed", task, i)
                    stops.append(f"crashed: {type(exc).__name__}: {exc}")
                    stages, steps = [0] * len(make_task(task).stages), 0
            rec.update(stages=stages, steps=steps, seconds=round(time.time() - t0, 2),
                       stopped=stops[0] if stops else None)
            if frames:
                from omega0.sim.env import render_video  # lazy: the simulator needs the sim extra

                rec["video"] = str(render_video(Path(cfg.out) / "videos" / f"{task}.mp4", frames, env.fps))
            records.append(rec)
    finally:
        for e in (fast_env, video_env):
            if e is not None:
                e.close()
    return records


def run_trials(cfg: RolloutConfig, progress: bool = True, workers: int | None = None) -> tuple[list, dict]:
    """Run every trial (spread over cfg.workers processes, or `workers`); returns (TrialResults, extras per task)."""


    from omega0.sim.tasks import make_task  # lazy: the simulator needs the sim extra

    workers = cfg.workers if workers is None else workers
    if workers <= 1:  # one job per task
        jobs = [(cfg, task, list(range(cfg.trials))) for task in cfg.tasks]
    else:  # one job per trial, the longest first (video trials, then the longest time limits): balanced workers
        limit = {t: make_task(t).time_limit_s for t in cfg.tasks}
        jobs = sorted(((cfg, task, [i]) for task in cfg.tasks for i in range(cfg.trials)),
                      key=lambda j: (not _filmed(cfg, j[2][0]), -limit[j[1]]))
    records: list[dict] = []
    bar = tqdm(total=len(cfg.tasks) * cfg.trials, desc=f"rollout {cfg.policy}", disable=not progress)
    if workers <= 1:
        for job in jobs:
            for rec in _run_job(job):
                records.append(rec)
            bar.update(len(job[2]))
    else:
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            for job_records in pool.imap_unordered(_run_job, jobs):
                records.extend(job_records)
                bar.update(len(job_records))
    bar.close()
    _release(_LOADED)
    order = {t: k for k, t in enumerate(cfg.tasks)}
    records.sort(key=lambda r: (order[r["task"]], r["trial"]))
    results = [TrialResult(r["task"], r["trial"], tuple(r["stages"])) for r in records]
    extras: dict = {}
    for task in cfg.tasks:
        recs = [r for r in records if r["task"] == task]
        ex = {"steps": [r["steps"] for r in recs], "seconds": [r["seconds"] for r in recs],
              "stopped": [(r["trial"], r["stopped"]) for r in recs if r.get("stopped")],
              "expert_stages": [r["expert_stages"] for r in recs if r["expert_stages"] is not None]}
        videos = [r["video"] for r in recs if r["video"]]
        if videos:
            ex["video"] = videos[-1]  # the task's last recorded trial
        if ex["expert_stages"]:
            ex["expert_success_rate"] = float(np.mean([all(st) for st in ex["expert_stages"]]))
        extras[task] = ex
    return results, extras


def evaluate(cfg: RolloutConfig, progress: bool = True) -> dict:
    """Run and score every trial (omega0.eval.metrics); with cfg.out, write the per-trial CSV (and
    the replays' expert runs), report.json, report.md and the charts. Returns the report."""
    results, extras = run_trials(cfg, progress=progress)
    report = score_trials(results)
    report["policy"] = cfg.policy
    report["seed"] = cfg.seed
    for task, ex in extras.items():
        report["tasks"][task]["mean_steps"] = float(np.mean(ex["steps"]))
        report["tasks"][task]["seconds_per_trial"] = float(np.mean(ex["seconds"]))
        if "expert_success_rate" in ex:
            report["tasks"][task]["expert_success_rate"] = 100.0 * ex["expert_success_rate"]
        report["tasks"][task]["stopped"] = len(ex["stopped"])
    report["stopped_trials"] = [{"task": task, "trial": trial, "reason": reason}
                                for task, ex in extras.items() for trial, reason in ex["stopped"]]
    if cfg.out:
        out = Path(cfg.out)
        out.mkdir(parents=True, exist_ok=True)
        write_trials_csv(out / "trials.csv", results)
        if cfg.policy == "replay":  # the expert runs the replays were recorded from, for comparison
            write_trials_csv(out / "expert_trials.csv", [
                TrialResult(t, i, tuple(s)) for t, ex in extras.items() for i, s in enumerate(ex["expert_stages"])
            ])

        write_report(report, out)  # report.json, report.md and the charts
        _write_trial_status(out, results, report["stopped_trials"])
    return report


def stop_summary(report: dict) -> str | None:
    """One line saying how many trials did not measure the policy (None when every trial did)."""
    stopped = report.get("stopped_trials") or []
    if not stopped:
        return None
    total = sum(t["trials"] for t in report["tasks"].values())
    first = stopped[0]
    return (f"{len(stopped)} of {total} trials were stopped, not failed (first: {first['task']} trial "
            f"{first['trial']}: {first['reason']}); these results do not measure the policy's skill "
            "(a broken checkpoint, e.g. NaN weights?); see trial_status.csv and report.json 'stopped_trials'")


def _write_trial_status(out: Path, results, stopped: list[dict]) -> None:
    """trial_status.csv (task,trial,status,reason: ok | stopped) and a section in report.md."""
    write_trial_status(out / "trial_status.csv", results, stopped)
    if stopped:
        md = out / "report.md"
        lines = ["", "## Trials stopped, not failed", "",
                 "These trials ended on the runtime's safety guard or crashed: they are not a measurement of the "
                 "policy's skill, and the rates above count them as failures only for lack of anything better.", ""]
        lines += [f"- {s['task']} trial {s['trial']}: {s['reason']}" for s in stopped]
        atomic_write_text(md, md.read_text() + "\n".join(lines) + "\n")


def write_trial_status(path: Path, results, stopped: list[dict]) -> None:
    """task,trial,status,reason (ok | stopped) for each trial, written atomically."""

    why = {(s["task"], int(s["trial"])): s["reason"] for s in stopped}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("task", "trial", "status", "reason"))
    for r in results:
        reason = why.get((r.task, r.trial))
        w.writerow((r.task, r.trial, "ok" if reason is None else "stopped", reason or ""))
    atomic_write_text(path, buf.getvalue())


def shipped_checkpoint() -> Path:
    """The policy shipped with omega0, or a clear error saying it is not there yet."""
    from omega0.sim.assets import shipped_policy_dir  # lazy: the simulator needs the sim extra

    directory = shipped_policy_dir()
    if not directory.is_dir():
        raise FileNotFoundError(
            f"no --checkpoint given and no policy is shipped yet ({directory} does not exist); pass "
            "--checkpoint DIR, or train one (`make demo`, or `omega0 sim collect ... --out DATA` then "
            "`omega0 train stage2/stage3 --config sim --dataset DATA --out RUN`) and copy its "
            f"RUN/step-XXXXXXXX directory to {directory}"
        )
    return directory


def replay_table(report: dict) -> str:
    """Expert vs replay success per task (a `--policy replay` run)."""
    lines = ["task                               expert success   replay success"]
    for task, r in report["tasks"].items():
        lines.append(f"{task:34s} {r.get('expert_success_rate', float('nan')):13.1f}%  {r['success_rate']:14.1f}%")
    return "\n".join(lines)

