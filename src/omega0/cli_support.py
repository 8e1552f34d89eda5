"""Small helpers shared by the command groups' `register` functions."""

from __future__ import annotations

import argparse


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
