"""`omega0 eval`: score per-trial annotations; run closed-loop rollouts in the simulator; offline
diagnostics of a checkpoint on a dataset."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from omega0.cli_support import UsageError, add_group, error_line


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
    from omega0.eval import offline

    offline.add_parser(sub)
    try:
        from omega0.eval import rollout
    except ImportError as exc:  # the simulator's extra may be missing
        r = sub.add_parser("rollout", help=f"closed-loop rollouts in the simulator [unavailable: {exc}]")
        r.set_defaults(func=lambda args, _e=exc: _unavailable(_e))
    else:
        rollout.add_parser(sub)


def _unavailable(exc: Exception) -> int:
    print(f"omega0 eval rollout is unavailable: {exc}", file=sys.stderr)
    return 2


def _score(args) -> int:
    from omega0.eval.metrics import TrialsFileError, format_table, read_trials_csv, score_trials

    if args.plot and Path(args.plot).exists() and not Path(args.plot).is_dir():
        raise UsageError(f"--plot {args.plot} is a file; give a directory (created if missing)")
    try:
        report = score_trials(read_trials_csv(args.file))
    except (TrialsFileError, ValueError) as exc:
        print(f"omega0 eval score: {error_line(exc)}", file=sys.stderr)
        return 2
    if args.plot:
        from omega0.eval.report import write_report

        for path in write_report(report, args.plot):
            print(f"wrote {path}", file=sys.stderr)
    print(json.dumps(report) if args.json else format_table(report))
    return 0
