"""The `omega0` command. It only parses and calls.

Each command group lives beside the code it drives, in a module `omega0.<pkg>.cli`
with a `register(subparsers)` function; this file only lists them, so that a group
can be added without touching the others. A group whose module fails to import
is shown with the import error rather than hiding it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (command name, module providing register(), one-line help)
COMMAND_GROUPS: list[tuple[str, str, str]] = [
    ("data", "omega0.data.cli", "write, validate, inspect and describe ω-HOME datasets"),
    ("tokenizer", "omega0.tokenizer.cli", "fit and evaluate the whole-body FAST tokenizer"),
    ("model", "omega0.models.cli", "inspect model presets"),
    ("cache", "omega0.training.cache_cli", "precompute frozen-encoder feature caches"),
    ("train", "omega0.training.cli", "train Stage 1, 2 or 3"),
    ("serve", "omega0.runtime.cli", "serve a policy over WebSocket"),
    ("sim", "omega0.sim.cli", "the embedded MuJoCo household benchmark"),
    ("eval", "omega0.eval.cli", "score annotations and run closed-loop rollouts"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="omega0", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"omega0 {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name, help_text in COMMAND_GROUPS:
        try:
            module = importlib.import_module(module_name)
            register = module.register
        except (ImportError, AttributeError) as exc:  # keep the CLI usable; say why the group is missing
            p = sub.add_parser(name, help=f"{help_text} [unavailable: {exc}]")
            p.set_defaults(func=lambda args, _e=exc, _n=name: _unavailable(_n, _e))
            continue
        register(sub, name, help_text)
    return parser


def _version() -> str:
    from omega0 import __version__

    return __version__


def _unavailable(name: str, exc: Exception) -> int:
    print(f"omega0 {name}: this command group could not be loaded: {exc}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        # A group given without a subcommand prints its own help.
        target = getattr(args, "_parser", parser)
        target.print_help()
        return 0 if args.command is None else 2
    rc = args.func(args)
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
