"""Small helpers shared by the command groups' `register` functions."""

from __future__ import annotations

import argparse
import math

# Exceptions that mean the user's input is wrong (matched by class name anywhere in the MRO, so
# that no heavy module is imported to name them): bad values and names, files that are missing,
# unreadable or malformed, checkpoints and caches that do not fit. `omega0` exits 2 on these.
USER_ERRORS = ("UsageError", "ValueError", "KeyError", "OSError", "CheckpointError", "CacheError",
               "SafetensorError", "RemoteError")


def is_user_error(exc: BaseException) -> bool:
    return any(cls.__name__ in USER_ERRORS for cls in type(exc).__mro__)


def error_line(exc: BaseException) -> str:
    """The exception's message on one line (a KeyError's without the quotes its str() adds)."""
    if isinstance(exc, KeyError) and len(exc.args) == 1 and isinstance(exc.args[0], str):
        msg = exc.args[0]
    else:
        msg = str(exc)
    lines = [line.strip() for line in msg.strip().splitlines() if line.strip()]
    return "; ".join(lines) or type(exc).__name__


class UsageError(ValueError):
    """A mistake in the command line or its inputs. `omega0` prints the message as one line
    (`omega0 CMD: message`) and exits 2; a message says what is wrong and how to fix it."""


def add_group(subparsers, name: str, help_text: str) -> tuple[argparse.ArgumentParser, object]:
    """Add a command group (`omega0 NAME ...`) and return (its parser, its subparsers).

    Give each subcommand `set_defaults(func=...)`; `func(args) -> int` is the exit code.
    `omega0 NAME` alone prints the group's help.
    """
    parser = subparsers.add_parser(name, help=help_text, description=help_text)
    parser.set_defaults(_parser=parser, func=None)
    return parser, parser.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")


def bounded(kind, lo=None, hi=None):
    """An argparse type: `kind` (int or float) within [lo, hi] and finite, else a one-line error."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        if (kind is float and not math.isfinite(v)) or (lo is not None and v < lo) or (hi is not None and v > hi):
            span = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
            raise argparse.ArgumentTypeError(f"{text} is not a finite value in {span}")
        return v

    return parse
