"""`omega0 bench`: the command line of omega0.eval.bench (it only parses and calls)."""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from pathlib import Path

from omega0.cli_support import UsageError, add_group
from omega0.eval.bench import __doc__ as DOC
from omega0.eval.bench.report import markdown
from omega0.eval.bench.run import run_bench
from omega0.eval.bench.tables import SCALES, TABLES, Bench, Scale
from omega0.registry import unknown_name
from omega0.sim.tasks import TASKS


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)
    p = sub.add_parser("paper", help="train and evaluate every row of one of the paper's tables",
                       description=DOC.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=DOC.split("\n\n", 1)[1])
    p.add_argument("--table", required=True, choices=sorted(TABLES))
    p.add_argument("--tasks", default="all", help="comma-separated task names, or 'all' (default)")
    p.add_argument("--trials", type=int, default=None, help="trials per task and seed (default: the scale's)")
    p.add_argument("--seeds", default="0", help="comma-separated evaluation seeds (trial i of seed s: layout s+i)")
    p.add_argument("--scale", default="quick", choices=sorted(SCALES))
    p.add_argument("--rows", default="", metavar="KEY,...",
                   help="only these rows (default: all); calls with other rows and the same --out share its data "
                        "and runs, so a table can be split over processes or machines")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the scale's)")
    p.add_argument("--pretrain-steps", type=int, default=None,
                   help="data table: Stage-2 steps of the pre-trained rows (default: --steps)")
    p.add_argument("--dataset", action="append", default=[], metavar="DIR",
                   help="train on these datasets instead of collecting demonstrations (repeatable)")
    p.add_argument("--pretrain-human", action="append", default=[], metavar="DIR",
                   help="data table: Stage-2 human-motion data (`omega0 human replay --out DIR`; repeatable)")
    p.add_argument("--pretrain-robot", action="append", default=[], metavar="DIR",
                   help="data table: Stage-2 robot data of tasks that are not evaluated (repeatable)")
    p.add_argument("--given-row", action="append", default=[], metavar="LABEL=DIR",
                   help="also evaluate this trained checkpoint by the table's protocol, as a row of its own "
                        "(not trained by the table's recipe; repeatable)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on control steps per trial")
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--workers", type=int, default=1, help="processes for collection and rollouts")
    p.add_argument("--allow-stops", action="store_true",
                   help="exit 0 even when trials were stopped by the safety guard or crashed (default: exit 1)")
    p.add_argument("--out", required=True, help="output directory (reused: a second run continues the first)")
    p.set_defaults(func=_main)


def _tasks(spec: str) -> tuple[str, ...]:
    names = sorted(TASKS) if spec.strip() == "all" else [t.strip() for t in spec.split(",") if t.strip()]
    for t in names:
        if t not in TASKS:
            raise unknown_name("task", t, TASKS)
    return tuple(names)


def _main(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        seeds = tuple(int(x) for x in args.seeds.split(",") if x.strip())
    except ValueError:
        raise UsageError(f"--seeds must be comma-separated integers, got {args.seeds!r}") from None
    scale, given = _scale(args), _given_rows(args.given_row)
    rows = tuple(k.strip() for k in args.rows.split(",") if k.strip())
    bench = Bench(table=args.table, tasks=_tasks(args.tasks), out=Path(args.out), scale=scale, seeds=seeds, rows=rows,
                  given=tuple(given),
                  datasets=tuple(args.dataset), video=not args.no_video, workers=max(1, args.workers),
                  pretrain={k: tuple(v) for k, v in (("human", args.pretrain_human), ("robot", args.pretrain_robot))
                            if v})
    table = run_bench(bench)
    print(markdown(table))
    return _report_stops(table, bench, args.allow_stops)


def _scale(args) -> Scale:
    """The chosen scale with --trials, --steps, --pretrain-steps and --max-steps applied."""
    scale = SCALES[args.scale]
    for name in ("trials", "steps", "pretrain_steps", "max_steps"):
        v = getattr(args, name)
        if v is not None:
            if v < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {v}")
            scale = replace(scale, **{name: v})
    return scale


def _given_rows(specs: list[str]) -> list[tuple[str, str]]:
    given = []
    for spec in specs:
        label, sep, ckpt = spec.partition("=")
        if not sep or not label.strip() or not ckpt.strip():
            raise UsageError(f"--given-row must be LABEL=DIR, got {spec!r}")
        given.append((label.strip(), ckpt.strip()))
    return given


def _report_stops(table: dict, bench: Bench, allow_stops: bool) -> int:
    """1 (and why, on stderr) when trials were stopped rather than failed, unless allowed; else 0."""
    stopped = [(r["label"], r["stopped"], r["trials"]) for r in table["rows"] if r.get("stopped")]
    if stopped:
        print(f"omega0 bench paper: trials stopped, not failed, in {len(stopped)} row(s): "
              + "; ".join(f"{label}: {n} of {total}" for label, n, total in stopped)
              + f"; these do not measure the policy's skill (see {bench.out}/{bench.table}.md and the rows' "
              "trial_status.csv)" + ("" if allow_stops else "; exiting 1 (--allow-stops to accept)"),
              file=sys.stderr)
        if not allow_stops:
            return 1
    return 0
