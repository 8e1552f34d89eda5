"""`omega0 eval`: score per-trial annotations; run closed-loop rollouts in the simulator; offline
diagnostics of a checkpoint on a dataset."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from omega0.cli_support import UsageError, add_group, bounded, error_line


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)
    p = sub.add_parser(
        "score",
        help="score a per-trial CSV (task,trial,stage,completed) with the paper's metrics",
        description="Score a long per-trial CSV with the header task,trial,stage,completed "
        "(one row per trial and stage, stages numbered from 1): success rate, subtask score "
        "and task progress per task and overall.",
    )
    p.add_argument("file", help="the per-trial CSV")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--plot", metavar="DIR", help="write bar charts (PNG) and a markdown table into DIR")
    p.set_defaults(func=_score)
    add_offline_parser(sub)
    try:
        add_rollout_parser(sub)
    except ImportError as exc:  # the simulator's extra may be missing
        r = sub.add_parser("rollout", help=f"closed-loop rollouts in the simulator [unavailable: {exc}]")
        r.set_defaults(func=lambda args, _e=exc: _unavailable(_e))


def add_offline_parser(subparsers) -> argparse.ArgumentParser:
    """Add `offline` to the `omega0 eval` group."""
    from omega0.eval import offline  # lazy: keeps `omega0 --help` from loading the training stack

    p = subparsers.add_parser(
        "offline",
        help="x0 / sampled-chunk errors and baselines of a checkpoint on a dataset's train and held-out episodes",
        description=offline.__doc__.split("\n\n")[0] + "\n\n" + offline.__doc__.split("\n\n")[2],
    )
    p.add_argument("--checkpoint", required=True, help="policy checkpoint dir (or a training run dir: its latest step)")
    p.add_argument("--dataset", required=True, help="the ω-HOME dataset directory")
    p.add_argument("--episodes", default=None, help="comma-separated episode indices (default: all)")
    p.add_argument("--val-episodes", type=int, default=None,
                   help="held-out episodes at the end of the dataset "
                   "(default: the checkpoint's training config, else 1)")
    p.add_argument("--batches", type=int, default=4, help="batches per group (0: every frame; default 4)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--samples", type=int, default=4, help="sampled chunks per frame (0: skip sampling; default 4)")
    p.add_argument("--timesteps", default=None, help="comma-separated timesteps of the x0 curve "
                   "(default 0,100,300,500,700,900,999)")
    p.add_argument("--seed", type=int, default=0, help="frames, noise and timesteps are drawn from this seed")
    p.add_argument("--noise-scale", type=float, default=None,
                   help="sampling temperature of the sampled chunks (default: the checkpoint's sample_noise_scale)")
    p.add_argument("--no-cache", action="store_true", help="run the encoders on raw frames even when caches exist")
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object (last line)")
    p.set_defaults(func=_offline)
    return p

def _offline(args) -> int:
    from omega0.eval import offline  # lazy: keeps `omega0 --help` from loading the training stack
    from omega0.models import CheckpointError  # lazy: a command loads what it runs
    from omega0.training.cache import CacheError  # lazy: a command loads what it runs
    from omega0.training.checkpoint import CheckpointError as RunError  # lazy: a command loads what it runs

    try:
        report = offline.diagnose(
            args.checkpoint, args.dataset, episodes=_int_list(args.episodes, "--episodes"),
            val_episodes=args.val_episodes, batches=args.batches, batch_size=args.batch_size, samples=args.samples,
            timesteps=_int_list(args.timesteps, "--timesteps"), seed=args.seed, noise_scale=args.noise_scale,
            use_cache=not args.no_cache, device=args.device)
    except (CheckpointError, RunError, CacheError, FileNotFoundError, ValueError, KeyError) as exc:
        print(f"omega0 eval offline: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report) if args.json else offline.format_table(report))
    return 0


def _int_list(spec: str | None, what: str) -> list[int] | None:
    if spec is None:
        return None
    try:
        return [int(x) for x in spec.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{what} must be comma-separated integers, got {spec!r}") from None


def add_rollout_parser(subparsers) -> argparse.ArgumentParser:
    """Add `rollout` to the `omega0 eval` group."""
    from omega0.eval import rollout  # lazy: a command loads what it runs

    p = subparsers.add_parser(
        "rollout",
        help="closed-loop rollouts of expert, replay, a checkpoint or a remote policy server in the simulator",
        description=rollout.__doc__.split("\n\n")[0],
    )
    p.add_argument("--policy", choices=rollout.POLICIES, required=True)
    p.add_argument("--checkpoint", default=None,
                   help="policy checkpoint directory (for --policy checkpoint; default: the shipped one)")
    p.add_argument("--url", default=None, metavar="ws://HOST:PORT",
                   help="policy server speaking omega0's policy protocol (for --policy remote; docs/protocol.md); "
                   f"an API key comes from ${rollout.API_KEY_ENV}")
    p.add_argument("--tasks", required=True, help="comma-separated task names, or 'all'")
    p.add_argument("--trials", type=bounded(int, 1, rollout.MAX_TRIALS), default=10,
                   help="trials per task (trial i uses seed SEED+i)")
    p.add_argument("--seed", type=bounded(int, 0, 2**31 - 1), default=0)
    p.add_argument("--max-steps", type=bounded(int, 1, 10**7), default=None,
                   help="cap on control steps per trial (default: the task's time limit)")
    p.add_argument("--controller", default=None, help="motion codec checkpoint dir (default: shipped)")
    p.add_argument("--execute", type=bounded(int, 1, 10_000), default=None,
                   help="executor: actions executed per plan (K)")
    p.add_argument("--delay", type=bounded(int, 0, rollout.MAX_DELAY), default=0,
                   help="executor: simulated inference latency in control steps (sets the RTC prefix; "
                        "no wall-clock time enters a rollout)")
    p.add_argument("--noise-scale", type=bounded(float, 0.0, 1.0), default=None,
                   help="executor: sampling temperature, the DDIM start noise's std in [0, 1] (default: the "
                        "checkpoint's diffusion.sample_noise_scale)")
    p.add_argument("--no-video", action="store_true", help="do not write the MP4s")
    p.add_argument("--workers", type=bounded(int, 1, 256), default=1,
                   help="parallel processes (trials are split among them)")
    p.add_argument("--allow-stops", action="store_true",
                   help="exit 0 even when the safety guard stopped trials or trials crashed (they are still "
                   "listed in trial_status.csv and the report)")
    p.add_argument("--out", default=None, help="write the CSV, report, plots and videos here")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object (last line)")
    p.set_defaults(func=run_rollout)
    return p


def _unavailable(exc: Exception) -> int:
    print(f"omega0 eval rollout is unavailable: {exc}", file=sys.stderr)
    return 2


def _score(args) -> int:
    # lazy: a command loads what it runs
    from omega0.eval.metrics import TrialsFileError, format_table, read_trials_csv, score_trials

    if args.plot and Path(args.plot).exists() and not Path(args.plot).is_dir():
        raise UsageError(f"--plot {args.plot} is a file; give a directory (created if missing)")
    try:
        report = score_trials(read_trials_csv(args.file))
    except (TrialsFileError, ValueError) as exc:
        print(f"omega0 eval score: {error_line(exc)}", file=sys.stderr)
        return 2
    if args.plot:
        from omega0.eval.report import write_report  # lazy: a command loads what it runs

        for path in write_report(report, args.plot):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:  # json.dumps escapes control characters itself
        print(json.dumps(report))
    else:  # task names are user text: never raw escape sequences on the terminal
        from omega0.data.format import printable  # lazy: a command loads what it runs

        print(format_table({**report, "tasks": {printable(k): v for k, v in report["tasks"].items()}}))
    return 0


def run_rollout(args: argparse.Namespace) -> int:
    """`omega0 eval rollout`; returns the exit code."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from omega0.eval.metrics import format_table  # lazy: a command loads what it runs
    from omega0.eval.rollout import (  # lazy: a command loads what it runs
        RolloutConfig,
        evaluate,
        parse_tasks,
        replay_table,
        shipped_checkpoint,
        stop_summary,
    )

    try:
        checkpoint = args.checkpoint
        if args.policy == "checkpoint" and not checkpoint:
            checkpoint = str(shipped_checkpoint())
        cfg = RolloutConfig(
            policy=args.policy, tasks=parse_tasks(args.tasks), trials=args.trials, seed=args.seed,
            checkpoint=checkpoint, out=args.out, max_steps=args.max_steps,
            controller_dir=args.controller, video=not args.no_video, execute=args.execute,
            delay=getattr(args, "delay", 0), noise_scale=getattr(args, "noise_scale", None),
            workers=getattr(args, "workers", 1), url=getattr(args, "url", None),
        )
    except (ValueError, KeyError, FileNotFoundError) as exc:
        print(f"omega0 eval rollout: {exc}", file=sys.stderr)
        return 2
    if cfg.policy == "remote" and cfg.checkpoint:
        print("omega0 eval rollout: --checkpoint is for --policy checkpoint; a remote policy is its server's "
              "(--url)", file=sys.stderr)
        return 2
    if cfg.checkpoint and not Path(cfg.checkpoint).is_dir():
        print(f"omega0 eval rollout: checkpoint {cfg.checkpoint} is not a directory", file=sys.stderr)
        return 2
    if cfg.policy == "remote":  # connect once before any trial: a wrong URL, key or server is one clear line
        from omega0.eval.rollout import connect_remote  # lazy: a command loads what it runs

        try:
            connect_remote(cfg.url, cfg.noise_scale).client.close()
        except Exception as exc:  # refused, handshake (401), protocol version, metadata, timeout
            print(f"omega0 eval rollout: cannot use the policy server {cfg.url}: {type(exc).__name__}: "
                  f"{error_line(exc)}", file=sys.stderr)
            return 2
    report = evaluate(cfg)
    print(format_table(report))
    if cfg.policy == "replay":
        print(replay_table(report))
    if args.json:
        print(json.dumps(report))
    stopped = stop_summary(report)
    if stopped is not None:
        allowed = getattr(args, "allow_stops", False)
        print(f"omega0 eval rollout: {'warning: ' if allowed else ''}{stopped}"
              + ("" if allowed else "; exit 1 (--allow-stops: exit 0)"), file=sys.stderr)
        return 0 if allowed else 1
    return 0
