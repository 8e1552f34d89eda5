"""Every command group loads, and --help works on every subcommand."""

import argparse
import importlib

import pytest

from omega0.cli import COMMAND_GROUPS, build_parser, main


@pytest.mark.parametrize("name,module", [(n, m) for n, m, _ in COMMAND_GROUPS])
def test_group_module_loads(name, module):
    mod = importlib.import_module(module)  # an ImportError here would hide the group from users
    assert callable(mod.register)


def _subcommands(parser: argparse.ArgumentParser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield prefix + (name,)
                yield from _subcommands(sub, prefix + (name,))


def test_help_on_every_subcommand(capsys):
    commands = list(_subcommands(build_parser()))
    assert len(commands) > len(COMMAND_GROUPS)
    for cmd in commands:
        with pytest.raises(SystemExit) as e:
            main([*cmd, "--help"])
        assert e.value.code == 0, cmd
        out = capsys.readouterr().out
        assert "usage: omega0 " + " ".join(cmd) in out, cmd
        assert "unavailable" not in out, cmd
