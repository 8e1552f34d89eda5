"""The `omega0` command. It only parses and calls.

Each command group lives beside the code it drives, in a module `omega0.<pkg>.cli`
with a `register(subparsers)` function; this file only lists them, so that a group
can be added without touching the others. A group whose module fails to import
is shown with the import error rather than hiding it.

One error rule for every command: a user error (a bad argument, a missing or malformed
file, an unknown name, a checkpoint that does not fit) prints one line, `omega0 CMD:
what is wrong`, and exits 2; any other exception prints one line saying it is an
internal error and exits 1. The traceback is shown only with `--debug` (anywhere on the
command line) or OMEGA0_DEBUG=1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import TYPE_CHECKING

from omega0.cli_support import error_line, is_user_error

if TYPE_CHECKING:  # what COMMAND_GROUPS loads at run time, spelled out for static import graphs (the layer
    # contract, drawings of the package): cli sits on top of every group. tests/test_cli.py keeps the two equal.
    import omega0.data.cli  # noqa: F401
    import omega0.eval.bench.cli  # noqa: F401
    import omega0.eval.cli  # noqa: F401
    import omega0.export.cli  # noqa: F401
    import omega0.models.cli  # noqa: F401
    import omega0.runtime.cli  # noqa: F401
    import omega0.runtime.deploy_cli  # noqa: F401
    import omega0.sim.cli  # noqa: F401
    import omega0.sim.human_cli  # noqa: F401
    import omega0.tokenizer.cli  # noqa: F401
    import omega0.training.cache_cli  # noqa: F401
    import omega0.training.cli  # noqa: F401

DEBUG_ENV = "OMEGA0_DEBUG"
DESCRIPTION = ("omega0: the ω-0 world-action model for humanoid whole-body loco-manipulation. Write and check "
               "ω-HOME datasets, fit the whole-body FAST tokenizer, train Stages 1-3, serve a policy, and run and "
               "score the embedded MuJoCo household benchmark.")

# (command name, module providing register(), one-line help)
COMMAND_GROUPS: list[tuple[str, str, str]] = [
    ("data", "omega0.data.cli", "write, validate, inspect and describe ω-HOME datasets"),
    ("tokenizer", "omega0.tokenizer.cli", "fit and evaluate the whole-body FAST tokenizer"),
    ("model", "omega0.models.cli", "inspect model presets"),
    ("cache", "omega0.training.cache_cli", "precompute frozen-encoder feature caches"),
    ("train", "omega0.training.cli", "train Stage 1, 2 or 3"),
    ("serve", "omega0.runtime.cli", "serve a policy over WebSocket"),
    ("export", "omega0.export.cli", "export a policy's update as an ONNX graph"),
    ("deploy", "omega0.runtime.deploy_cli", "deploy on a real G1: stream latents to SONIC over ZMQ"),
    ("sim", "omega0.sim.cli", "the embedded MuJoCo household benchmark"),
    ("eval", "omega0.eval.cli", "score annotations and run closed-loop rollouts"),
    ("human", "omega0.sim.human_cli", "human motion for Stage 2: retarget to the G1, replay, filter, record"),
    ("bench", "omega0.eval.bench.cli", "reproduce the paper's tables on the embedded benchmark"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="omega0", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"omega0 {_version()}")
    parser.add_argument("--debug", action="store_true",
                        help=f"show the traceback of an error (also anywhere after the command, or {DEBUG_ENV}=1)")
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
    from omega0 import __version__  # lazy: a command loads what it runs

    return __version__


def _unavailable(name: str, exc: Exception) -> int:
    print(f"omega0 {name}: this command group could not be loaded: {exc}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get(DEBUG_ENV, "").strip() not in ("", "0")
    argv = [a for a in argv if a != "--debug"]
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        # A group given without a subcommand prints its own help.
        target = getattr(args, "_parser", parser)
        target.print_help()
        return 0 if args.command is None else 2
    command = " ".join(str(c) for c in (args.command, getattr(args, f"{args.command}_command", None)) if c)
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"omega0 {command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `omega0 ... | head`: the reader left; nothing to report
        try:
            sys.stdout = open(os.devnull, "w")  # no second error when Python flushes stdout at exit
        except OSError:
            pass
        return 1
    except Exception as exc:  # noqa: BLE001 - the one place every command's errors end up
        if debug:
            raise
        if is_user_error(exc):
            print(f"omega0 {command}: {error_line(exc)}", file=sys.stderr)
            return 2
        print(f"omega0 {command}: internal error: {type(exc).__name__}: {error_line(exc)} "
              f"(rerun with --debug for the traceback, and please report it)", file=sys.stderr)
        return 1
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
