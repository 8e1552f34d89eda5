"""`omega0 model ...`: inspect model presets (built on the meta device; nothing is downloaded)."""

from __future__ import annotations

import argparse
import json
import sys

from omega0.cli_support import add_group


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)
    p = sub.add_parser("summary", help="parameters per component and FLOPs per policy update",
                       description="Build PRESET on the meta device and print parameters per component and "
                                   "FLOPs per policy update (encoders once, predictor once, DiT per DDIM step).")
    p.add_argument("preset", help="tiny | sim | full")
    p.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the preset's)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.set_defaults(func=_summary)
    q = sub.add_parser("presets", help="list the model presets")
    q.set_defaults(func=_presets)


def _summary(args: argparse.Namespace) -> int:
    # lazy: a command loads what it runs
    from omega0.models.config import PRESETS
    from omega0.models.summary import PAPER_FORWARD_S, implied_h100_seconds, summarize

    if args.preset not in PRESETS:
        import difflib  # lazy: a command loads what it runs

        close = difflib.get_close_matches(args.preset, PRESETS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        print(f"omega0 model summary: unknown preset {args.preset!r}{hint}; known: {sorted(PRESETS)}", file=sys.stderr)
        return 2
    s = summarize(args.preset, steps=args.steps)
    h100 = implied_h100_seconds(s.total_gflops)
    if args.json:
        print(json.dumps({"preset": s.preset, "params": s.params, "trainable": s.trainable, "gflops": s.gflops,
                          "total_gflops": s.total_gflops, "steps": s.steps, "implied_h100_s_at_40pct": h100}))
        return 0
    print(s.format())
    print(f"implied H100 time at 40% of 989 TFLOPS bf16: {h100 * 1e3:.2f} ms "
          f"(paper: {PAPER_FORWARD_S * 1e3:.0f} ms per forward pass)")
    return 0


def _presets(args: argparse.Namespace) -> int:
    from omega0.models.config import PRESETS  # lazy: a command loads what it runs

    for name in sorted(PRESETS):
        print(name)
    return 0
