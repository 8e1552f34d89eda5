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


def test_static_group_imports_match_the_command_groups():
    """cli.py's TYPE_CHECKING imports (what static import graphs see) are the modules COMMAND_GROUPS loads."""
    import ast
    from pathlib import Path

    import omega0.cli

    tree = ast.parse(Path(omega0.cli.__file__).read_text())
    block = next(n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", None) == "TYPE_CHECKING")
    static = {a.name for n in block.body if isinstance(n, ast.Import) for a in n.names}
    assert static == {m for _, m, _ in COMMAND_GROUPS}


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


# ---------------------------------------------------------------- one error rule (issue 15 #9)

X = "/nonexistent/omega0-bad"

# Every leaf subcommand with arguments a user gets wrong. Each must answer with one line
# `omega0 CMD: ...` on stderr and exit 2 (`data validate` reports problems and exits 1),
# never a traceback. A new subcommand must be added here.
BAD_INVOCATIONS = {
    ("data", "synth"): [["--out", "{tmp}/o", "--episodes", "1", "--embodiment", "bogus"]],
    ("data", "validate"): [[X]],
    ("data", "stats"): [[X]],
    ("data", "info"): [[X]],
    ("data", "merge"): [["{tmp}/m", X]],
    ("tokenizer", "fit"): [["--dataset", X, "--out", "{tmp}/tok"]],
    ("tokenizer", "eval"): [["--tokenizer", X, "--dataset", X]],
    ("model", "summary"): [["bogus"]],
    ("model", "presets"): [],
    ("cache", "build"): [["--dataset", X, "--encoder", "t5"], ["--dataset", X, "--encoder", "t5", "--config", "bogus"]],
    ("cache", "ls"): [["--dataset", X]],
    ("train", "stage1"): [["--dataset", X]],
    ("train", "stage2"): [["--dataset", X], ["--dataset", X, "--resume", X], ["--resume", "{tmp}"], ["bogus=1"],
                          ["--set", "model.dit.depth=deep"]],
    ("train", "stage3"): [["--dataset", X]],
    ("train", "vision"): [["--dataset", X, "--out", "{tmp}/v"]],
    ("serve", "policy"): [["--checkpoint", X], ["--checkpoint", "{tmp}"],
                          ["--checkpoint", "{tmp}", "--host", "0.0.0.0"]],
    ("export", "onnx"): [["--checkpoint", X, "--out", "{tmp}/o"], ["--checkpoint", "{tmp}", "--out", "{tmp}"]],
    ("deploy", "sonic"): [["--checkpoint", X, "--zmq", "127.0.0.1:0", "--robot", "127.0.0.1", "--sonic-decoder", X,
                           "--task", "t", "--camera", "blank"]],
    ("deploy", "stamp"): [["--checkpoint", X, "--sim"], ["--checkpoint", "{tmp}", "--sonic-decoder", X]],
    ("sim", "tasks"): [],
    ("sim", "fit-controller"): [["--preset", "bogus", "--steps", "1"]],
    ("sim", "collect"): [["--task", "bogus", "--episodes", "1", "--out", "{tmp}/c"]],
    ("sim", "object-labels"): [["--task", "bogus", "--episodes", "1", "--seed", "0", "--out", "{tmp}/l.npz"],
                               ["--task", "pick_and_place", "--episodes", "0", "--seed", "0", "--out", "{tmp}/l.npz"]],
    ("sim", "task-images"): [["--tasks", "bogus", "--out", "{tmp}/img"]],
    ("sim", "merge"): [["{tmp}/m", X]],
    ("eval", "score"): [[X], ["{csv}", "--plot", "{csv}"]],
    ("eval", "offline"): [["--checkpoint", X, "--dataset", X]],
    ("eval", "rollout"): [["--policy", "expert", "--tasks", "bogus"]],
    ("human", "replay"): [["--source", X, "--out", "{tmp}/h"],
                          ["--source", "holosoma", "--wheel", X, "--out", "{tmp}/h"]],
    ("human", "retarget"): [["--source", X]],
    ("human", "image"): [["--source", X, "--out", "{tmp}/h.png"]],
    ("bench", "paper"): [["--table", "main", "--tasks", "bogus", "--out", "{tmp}/b"],
                         ["--table", "main", "--seeds", "x", "--out", "{tmp}/b"]],
}


def _leaves(parser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if any(isinstance(a, argparse._SubParsersAction) for a in sub._actions):
                    yield from _leaves(sub, prefix + (name,))
                else:
                    yield prefix + (name,)


def test_every_subcommand_has_bad_invocations():
    assert set(_leaves(build_parser())) == set(BAD_INVOCATIONS)


@pytest.mark.parametrize("cmd", sorted(BAD_INVOCATIONS), ids=" ".join)
def test_user_errors_are_one_line_and_exit_2(cmd, tmp_path, capsys, monkeypatch):
    import torch

    torch.set_num_threads(1)
    monkeypatch.delenv("OMEGA0_API_KEY", raising=False)
    monkeypatch.delenv("OMEGA0_DEBUG", raising=False)
    csv = tmp_path / "t.csv"
    csv.write_text("task,trial,stage,completed\nA,0,1,1\n")
    for argv in BAD_INVOCATIONS[cmd]:
        argv = [a.format(tmp=tmp_path, csv=csv) for a in argv]
        rc = main([*cmd, *argv])
        err = capsys.readouterr().err
        assert "Traceback" not in err, (cmd, argv, err)
        want = 1 if cmd == ("data", "validate") else 2
        assert rc == want, (cmd, argv, rc, err)
        if cmd != ("data", "validate"):
            lines = [ln for ln in err.splitlines() if ln.startswith("omega0 ")]
            assert len(lines) == 1 and lines[0].startswith("omega0 " + " ".join(cmd) + ": "), (cmd, argv, err)


def test_debug_shows_the_traceback_and_internal_errors_say_so(monkeypatch, capsys):
    import omega0.cli_support
    from omega0.sim import cli as sim_cli

    def broken(args):
        raise TypeError("a bug")

    monkeypatch.setattr(sim_cli, "_tasks", broken)
    assert main(["sim", "tasks"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("omega0 sim tasks: internal error: TypeError: a bug") and "--debug" in err
    with pytest.raises(TypeError):
        main(["sim", "tasks", "--debug"])
    monkeypatch.setenv("OMEGA0_DEBUG", "1")
    with pytest.raises(TypeError):
        main(["sim", "tasks"])
    assert omega0.cli_support.is_user_error(FileNotFoundError()) and not omega0.cli_support.is_user_error(TypeError())
