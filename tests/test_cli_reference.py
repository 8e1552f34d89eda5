"""docs/cli.md is what scripts/gen_cli_reference.py writes from the parsers now (issue 32).

A parser changed without regenerating the page fails here; the second half checks that the
comparison does catch such a change and names the command.
"""

import argparse

import pytest


@pytest.fixture(scope="module")
def gen(load_script):
    return load_script("gen_cli_reference")


def _find(parser: argparse.ArgumentParser, *words: str) -> argparse.ArgumentParser:
    for word in words:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[word]
    return parser


def test_committed_page_is_current(gen):
    page = gen.OUT.read_text(encoding="utf-8")
    expected = gen.render()
    where = gen.first_difference(expected, page)
    assert where is None, f"docs/cli.md is out of date at `{where}`: run `python scripts/gen_cli_reference.py`"
    assert page == expected
    assert gen.main(["--check"]) == 0


def test_every_subcommand_has_a_section(gen):
    page = gen.OUT.read_text(encoding="utf-8")
    commands = [" ".join(("omega0",) + cmd) for cmd, _, _ in gen.walk(gen.build_parser())]
    assert len(commands) > 12
    for cmd in commands:
        assert f"`{cmd}`\n" in page, cmd
        assert f"usage: {cmd} " in page, cmd


def test_width_is_fixed(gen, monkeypatch):
    baseline = gen.render()
    monkeypatch.setenv("COLUMNS", "40")
    assert gen.render() == baseline  # the terminal the generator runs in does not matter


def test_planted_option_is_detected(gen, tmp_path, capsys):
    page = tmp_path / "cli.md"
    assert gen.main(["--out", str(page)]) == 0
    ok, _ = gen.check(page)
    assert ok

    planted = gen.build_parser()
    _find(planted, "sim", "collect").add_argument("--planted-option", help="not in the committed page")
    changed = gen.render(planted)
    assert "--planted-option" in changed
    assert gen.first_difference(changed, page.read_text(encoding="utf-8")) == "omega0 sim collect"

    ok, message = gen.check(page, parser=planted)
    assert not ok
    assert "`omega0 sim collect`" in message and "gen_cli_reference.py" in message

    # The command line: --check against a page written before the change exits 1 and says what to do.
    page.write_text(changed, encoding="utf-8")  # as if the page held the planted option and the parser did not
    capsys.readouterr()
    assert gen.main(["--check", "--out", str(page)]) == 1
    err = capsys.readouterr().err
    assert "`omega0 sim collect`" in err and "run `python scripts/gen_cli_reference.py`" in err


def test_removed_and_added_commands_are_named(gen):
    page = gen.render()
    planted = gen.build_parser()
    sub = next(a for a in _find(planted, "sim")._actions if isinstance(a, argparse._SubParsersAction))
    sub.add_parser("planted-cmd", help="a subcommand the page lacks")
    assert gen.first_difference(gen.render(planted), page) in ("omega0 sim", "omega0 sim planted-cmd")
    assert gen.first_difference(page, gen.render(planted)) in ("omega0 sim", "omega0 sim planted-cmd")
