"""`omega0 sim ...`: fit the latent controller, record demonstrations, merge datasets."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from omega0.cli_support import UsageError, add_group
from omega0.data.cli import add_merge_parser

logger = logging.getLogger(__name__)
# Headless rendering (software EGL) unless the user chose a backend; must precede `import mujoco`.
os.environ.setdefault("MUJOCO_GL", "egl")


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)
    _add_tasks_parser(sub)
    _add_object_labels_parser(sub)
    _add_fit_controller_parser(sub)
    _add_collect_parser(sub)
    _add_task_images_parser(sub)
    add_merge_parser(sub, help_text="merge ω-HOME datasets into a new one (`omega0 data merge`)")


def _add_tasks_parser(sub) -> None:
    p = sub.add_parser(
        "tasks",
        help="list the simulator's tasks with their stages and time limits",
        description="List every registered task: its name (for --task), time limit and numbered stages "
        "(the stage numbers of `omega0 eval score`).",
    )
    p.add_argument("--json", action="store_true", help="print the list as one JSON array")
    p.set_defaults(func=_tasks)


def _add_object_labels_parser(sub) -> None:
    p = sub.add_parser(
        "object-labels",
        help="record camera frames labelled with the task objects' positions (privileged, for vision training)",
        description="Run the task's expert (DART noise, jittered grasp stance) on seeds SEED.. and keep every "
        "n-th frame: ego and exo images with each task object's position in the robot's heading frame. "
        "The .npz feeds `omega0 train vision --labels` and experiments/vision_probe.py.",
    )
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--seed", type=int, required=True, help="episode i uses seed SEED+i")
    p.add_argument("--every", type=int, default=6, help="keep every n-th control step (default 6)")
    p.add_argument("--action-noise", type=float, default=0.08)
    p.add_argument("--stance-jitter", type=float, default=0.12, help="pick_and_place only")
    p.add_argument("--keep-failed", action="store_true", help="also keep episodes the expert failed")
    p.add_argument("--out", type=Path, required=True, help="the .npz to write (replaced atomically)")
    p.set_defaults(func=_object_labels)


def _add_fit_controller_parser(sub) -> None:
    p = sub.add_parser(
        "fit-controller",
        help="train the motion codec (the simulator's SONIC-shaped latent controller)",
        description="Train the motion codec on synthetic whole-body motions and/or expert motions, "
        "report reconstruction (and, with experts, closed-loop tracking) errors, and save the checkpoint.",
    )
    p.add_argument("--out", type=Path, default=None, help="checkpoint directory (default: the shipped asset dir)")
    p.add_argument("--steps", type=int, default=3000,
                   help="optimizer steps of the first round (the fine-tuning round adds half as many)")
    p.add_argument("--preset", default="sim", help="codec size preset (tiny, sim)")
    p.add_argument(
        "--source", choices=("synthetic", "experts", "mixed"), default="mixed",
        help="training motions: synthetic, the task experts' references, or both (experts need omega0.sim.experts)",
    )
    p.add_argument("--motions", type=int, default=400, help="number of synthetic motions (8 s each)")
    p.add_argument("--closed-loop-motions", type=int, default=40,
                   help="synthetic motions tracked in the World through the first codec, added for a fine-tuning round")
    p.add_argument("--expert-episodes", type=int, default=4, help="expert episodes per task for expert motions")
    p.add_argument("--task-episodes", default="", metavar="TASK=N,...",
                   help="expert episodes of these tasks instead of --expert-episodes (e.g. clean_bed=16)")
    p.add_argument("--tasks", default="", help="comma-separated tasks for expert motions (default: all)")
    p.add_argument("--track-episodes", type=int, default=2, help="expert episodes per task for the tracking report")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--joints", choices=("absolute", "relative"), default="absolute",
                   help="encode absolute joint targets (smooth; errors do not carry over) or targets relative to "
                   "the current joints (the codec before 2026-12-15)")
    p.add_argument("--latent-noise", type=float, default=0.05,
                   help="std of the noise added to the latent the decoder sees in training (robustness to policy "
                        "errors)")
    p.add_argument("--temporal-weight", type=float, default=0.005,
                   help="weight of the consecutive-frame latent difference (a smoother latent)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--workers", type=int, default=1, help="parallel processes for the expert episodes")
    p.add_argument("--init", type=Path, default=None,
                   help="fine-tune this codec checkpoint instead of a new one (its sizes and settings are kept)")
    p.add_argument("--decoder-only", action="store_true",
                   help="with --init: train its decoder alone; the encoder and its latents stay as they are, so "
                        "policies trained on them keep working")
    p.add_argument("--decoder-hidden", type=int, default=None,
                   help="the decoder's width (default: the codec's); with --init, a new size starts the decoder "
                        "afresh (with --decoder-only, under the frozen encoder)")
    p.add_argument("--decoder-depth", type=int, default=None, help="the decoder's hidden layers (as --decoder-hidden)")
    p.add_argument("--human", default=None, metavar="SOURCE",
                   help="add human motion retargeted to the G1 to the training motions: 'holosoma' (the demo "
                        "motions of the holosoma-retargeting wheel) or a joint-position .npz file or folder")
    p.add_argument("--human-repeat", type=int, default=4, help="each human sample this many times")
    p.add_argument("--wheel", default=None, help="the holosoma wheel (default: as `omega0 human` finds it)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON line at the end")
    p.set_defaults(func=_fit_controller)


def _add_collect_parser(sub) -> None:
    p = sub.add_parser(
        "collect",
        help="record expert demonstrations through the latent controller into an ω-HOME dataset",
        description="The expert's reference goes encoder -> latent -> decoder -> robot; the recorded action is "
        "[latent 64, hand 2] and states/images are those of the motion the decoder produced.",
    )
    p.add_argument("--task", required=True, help="task name (`omega0 sim tasks` lists them)")
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--out", type=Path, required=True, help="dataset directory (created; must not exist)")
    p.add_argument("--workers", type=int, default=1, help="parallel workers (one renderer each)")
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED+i")
    p.add_argument("--keep-failed", action="store_true", help="also keep episodes where the expert failed")
    p.add_argument("--max-steps", type=int, default=None,
                   help="cap on control steps per episode (default: the task's time limit)")
    p.add_argument("--controller", type=Path, default=None, help="motion codec checkpoint dir (default: shipped)")
    p.add_argument("--no-replay-check", action="store_true",
                   help="skip replaying each episode's recorded latents open-loop (reported as replay success)")
    p.add_argument("--action-noise", type=float, default=0.0, metavar="SIGMA",
                   help="DART-style: add N(0, SIGMA^2) to the EXECUTED latent (raw units, recorded latents have "
                        "std ~0.23); the recorded latent stays the expert's clean one (implies --no-replay-check)")
    p.add_argument("--stance-jitter", type=float, default=0.0, metavar="M",
                   help="vary where the expert stands to grasp by U(-M, M) m forward and sideways "
                        "(pick_and_place), so the arm's reach varies")
    p.add_argument("--oracle", action="store_true",
                   help="record the perception oracle's state (embodiment g1_dex3_oracle: the robot's state followed "
                        "by the task objects' positions in its heading frame; a diagnostic, never deployable)")
    p.add_argument("--dagger", type=Path, default=None, metavar="CHECKPOINT",
                   help="a DAgger round (takeover variant, omega0.eval.dagger): this policy checkpoint drives from the "
                        "reset (as `eval rollout --policy checkpoint`), the expert takes over at a step drawn per "
                        "episode and finishes it; the frames from the takeover on are recorded with the expert's "
                        "labels (pick_and_place)")
    p.add_argument("--beta", type=float, default=0.0, metavar="B",
                   help="with --dagger: each episode is a plain expert episode with probability B (default 0)")
    p.add_argument("--takeover-range", default=None, metavar="LO,HI",
                   help="with --dagger: the takeover step is drawn uniformly from LO..HI control steps "
                        "(default 60,240: where the shipped policy stalls before the grasp)")
    p.add_argument("--policy-alone", action="store_true",
                   help="with --dagger: also run each seed's policy for the whole episode and report whether it "
                        "solves the task alone")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line at the end")
    p.set_defaults(func=_collect)


def _add_task_images_parser(sub) -> None:
    p = sub.add_parser(
        "task-images",
        help="write per-task contact sheets (ego / exo / exo depth at start, middle, end) as PNGs",
        description="Runs each task's expert through the latent controller once and writes <task>.png into OUT.",
    )
    p.add_argument("--out", type=Path, default=Path("docs/images"))
    p.add_argument("--tasks", default="all", help="comma-separated task names, or 'all'")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--from-datasets", type=Path, default=None,
                   help="take episode 0 of DIR/<task> (datasets written by `sim collect`) instead of running the "
                        "expert")
    p.set_defaults(func=_task_images)


def _setup_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")


def _tasks(args: argparse.Namespace) -> int:
    from omega0.data.keys import FPS  # lazy: a command loads what it runs
    from omega0.sim.tasks import TASKS  # lazy: a command loads what it runs

    rows = [{"name": name, "time_limit_s": cls.time_limit_s, "max_steps": cls().max_steps(FPS),
             "stages": list(cls.stages)} for name, cls in TASKS.items()]
    if args.json:
        print(json.dumps(rows))
        return 0
    for row in rows:
        print(f"{row['name']}  (time limit {row['time_limit_s']:g} s = {row['max_steps']} steps at {FPS} fps)")
        for i, stage in enumerate(row["stages"], 1):
            print(f"  {i}. {stage}")
    return 0


def _task_counts(spec: str) -> tuple[tuple[str, int], ...]:
    """'clean_bed=16,mop_floor=8' -> (("clean_bed", 16), ("mop_floor", 8)); a clear error otherwise."""
    from omega0.registry import unknown_name  # lazy: a command loads what it runs
    from omega0.sim.tasks import TASKS  # lazy: a command loads what it runs

    out = []
    for item in filter(None, spec.split(",")):
        task, sep, n = item.partition("=")
        if not sep or not n.strip().isdigit():
            raise ValueError(f"--task-episodes: {item!r} is not TASK=N")
        if task not in TASKS:
            raise unknown_name("task", task, TASKS, ValueError)
        out.append((task, int(n)))
    return tuple(out)


def _fit_controller(args: argparse.Namespace) -> int:
    _setup_logging()
    # lazy: a command loads what it runs
    from omega0.sim.codec import FitControllerConfig, fit_controller, format_report

    cfg = FitControllerConfig(
        out=str(args.out) if args.out else None, steps=args.steps, preset=args.preset, source=args.source,
        motions=args.motions, closed_loop_motions=args.closed_loop_motions, expert_episodes=args.expert_episodes,
        tasks=tuple(t for t in args.tasks.split(",") if t), track_episodes=args.track_episodes, seed=args.seed,
        joints=args.joints, latent_noise=args.latent_noise, temporal_weight=args.temporal_weight,
        threads=args.threads, workers=args.workers, init=str(args.init) if args.init else None,
        decoder_only=args.decoder_only, task_episodes=_task_counts(args.task_episodes), human=args.human,
        human_repeat=args.human_repeat, wheel=args.wheel, decoder_hidden=args.decoder_hidden,
        decoder_depth=args.decoder_depth,
    )
    report = fit_controller(cfg)
    print(format_report(report))
    if args.json:
        print(json.dumps(report))
    return 0


def _collect(args: argparse.Namespace) -> int:
    _setup_logging()
    from omega0.registry import unknown_name  # lazy: a command loads what it runs
    from omega0.sim.collect import CollectConfig, collect, describe_summary  # lazy: a command loads what it runs
    from omega0.sim.tasks import TASKS  # lazy: a command loads what it runs

    if args.task not in TASKS:
        raise UsageError(f"{unknown_name('task', args.task, TASKS).args[0]} (`omega0 sim tasks` lists them)")

    cfg = CollectConfig(
        task=args.task, episodes=args.episodes, workers=args.workers, seed=args.seed,
        keep_failed=args.keep_failed, max_steps=args.max_steps,
        controller_dir=str(args.controller) if args.controller else None,
        replay_check=not args.no_replay_check and not args.action_noise, action_noise=args.action_noise,
        stance_jitter=args.stance_jitter, embodiment="g1_dex3_oracle" if args.oracle else "g1_dex3",
    )
    if args.oracle and args.dagger is not None:
        raise UsageError("--oracle and --dagger cannot be combined yet")
    if args.dagger is not None:
        return _collect_dagger(args, cfg)
    if args.beta or args.takeover_range or args.policy_alone:
        raise UsageError("--beta, --takeover-range and --policy-alone need --dagger CHECKPOINT")
    summary = collect(args.out, cfg)
    print(describe_summary(summary, args.out))
    if args.json:
        print(json.dumps(summary))
    return 0 if summary["kept"] > 0 else 1


def _collect_dagger(args: argparse.Namespace, cfg) -> int:
    """`sim collect --dagger`: one DAgger round (omega0.eval.dagger; imported here: eval drives the policy)."""
    import dataclasses  # lazy: a command loads what it runs

    from omega0.eval.dagger import TAKEOVER_RANGE, DaggerConfig, collect_dagger  # lazy: a command loads what it runs

    rng = TAKEOVER_RANGE
    if args.takeover_range:
        try:
            lo, hi = (int(v) for v in args.takeover_range.split(","))
        except ValueError:
            raise UsageError(f"--takeover-range: {args.takeover_range!r} is not LO,HI (control steps)") from None
        rng = (lo, hi)
    if not args.dagger.exists():
        raise UsageError(f"--dagger: no checkpoint at {args.dagger}")
    try:
        dcfg = DaggerConfig(collect=dataclasses.replace(cfg, replay_check=False), checkpoint=str(args.dagger),
                            beta=args.beta, takeover_range=rng, policy_alone=args.policy_alone)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    summary = collect_dagger(args.out, dcfg)
    alone = (f"; alone, for the whole episode, it solved {summary['policy_alone_succeeded']}"
             if "policy_alone_succeeded" in summary else "")
    print(
        f"{summary['task']} DAgger round: {summary['kept']} episodes kept of {summary['attempted']} -> {args.out}\n"
        f"  policy solved {summary['policy_solved_before_takeover']} of {summary['policy_episodes']} before the "
        f"takeover{alone}; the expert took over {summary['takeovers']} times (steps {rng[0]}..{rng[1]}) and "
        f"succeeded {summary['expert_succeeded_after_takeover']}; plain expert episodes (--beta) "
        f"{summary['expert_episodes_succeeded']}/{summary['expert_episodes']}  "
        f"[{summary['seconds_per_episode']:.2f} s/episode]"
    )
    if args.json:
        print(json.dumps(summary))
    return 0 if summary["kept"] > 0 else 1


def _task_images(args: argparse.Namespace) -> int:
    _setup_logging()
    from PIL import Image  # lazy: a command loads what it runs

    from omega0.fileio import atomic_write  # lazy: a command loads what it runs
    from omega0.registry import unknown_name  # lazy: a command loads what it runs
    from omega0.sim.collect import load_codec  # lazy: a command loads what it runs
    from omega0.sim.preview import task_contact_sheet  # lazy: a command loads what it runs
    from omega0.sim.tasks import TASKS  # lazy: a command loads what it runs

    tasks = sorted(TASKS) if args.tasks == "all" else [t for t in args.tasks.split(",") if t]
    for task in tasks:
        if task not in TASKS:
            raise UsageError(f"{unknown_name('task', task, TASKS).args[0]} (`omega0 sim tasks` lists them)")
    codec = load_codec() if args.from_datasets is None else None
    args.out.mkdir(parents=True, exist_ok=True)
    for task in tasks:
        dataset = None if args.from_datasets is None else args.from_datasets / task
        sheet, picks, stages = task_contact_sheet(task, args.seed, codec=codec, dataset=dataset)
        image = Image.fromarray(sheet)
        path = atomic_write(args.out / f"{task}.png", lambda tmp, im=image: im.save(tmp, format="PNG", optimize=True))
        print(f"wrote {path} ({path.stat().st_size // 1024} KB; rows ego/exo/exo depth at steps {picks}; "
              f"stages {stages})")
    return 0


def _object_labels(args) -> int:
    from omega0.sim.object_labels import labelled_frames, save_labels  # lazy: a command loads what it runs
    from omega0.sim.tasks import make_task  # lazy: a command loads what it runs

    try:
        make_task(args.task)
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        frames = labelled_frames(args.task, list(range(args.seed, args.seed + args.episodes)), every=args.every,
                                 action_noise=args.action_noise, stance_jitter=args.stance_jitter,
                                 keep_failed=args.keep_failed)
        save_labels(frames, args.out)
    except (ValueError, KeyError) as exc:
        print(f"omega0 sim object-labels: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"task": frames.task, "bodies": frames.bodies, "frames": int(len(frames.positions)),
                      "out": str(args.out)}))
    return 0
