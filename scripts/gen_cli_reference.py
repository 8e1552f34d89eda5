"""Write docs/cli.md, the command-line reference, from omega0's argparse parsers.

    python scripts/gen_cli_reference.py           # (re)write docs/cli.md
    python scripts/gen_cli_reference.py --check   # exit 1 if docs/cli.md is not what the parsers give now

One section per command group and per subcommand: its one-line help and its `--help` text, formatted
at a fixed width (WIDTH columns, whatever the terminal) so the page is the same on every machine.
tests/test_cli_reference.py runs the check, so a parser changed without regenerating the page fails
`make test`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "cli.md"
WIDTH = 100
HEADING = re.compile(r"^(#{2,3}) `(omega0(?: [^`]*)?)`$")
REGENERATE = "python scripts/gen_cli_reference.py"

HEADER = f"""# Command-line reference

Every `omega0` command and its `--help`, generated from the parsers by `{REGENERATE}`
(do not edit this page by hand: `make test` fails when it is not what the parsers give).
[Getting started](getting-started.md#command-line-reference) has the commands in a table with what each is for.
"""


@contextlib.contextmanager
def _fixed_width(width: int = WIDTH) -> Iterator[None]:
    """argparse wraps at the terminal's width (shutil.get_terminal_size reads $COLUMNS first)."""
    saved = {k: os.environ.get(k) for k in ("COLUMNS", "LINES")}
    os.environ["COLUMNS"], os.environ["LINES"] = str(width), "50"
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def build_parser() -> argparse.ArgumentParser:
    from omega0.cli import build_parser as _build

    with _fixed_width():  # subparsers' prog strings are formatted when they are added
        return _build()


def walk(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()
         ) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser, str]]:
    """(command words, parser, one-line help) for every subcommand, depth first, in the parsers' order."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield prefix + (name,), sub, helps.get(name, "")
                yield from walk(sub, prefix + (name,))


def _help(parser: argparse.ArgumentParser) -> str:
    with _fixed_width():
        return parser.format_help().rstrip() + "\n"


def _section(cmd: tuple[str, ...], parser: argparse.ArgumentParser, summary: str) -> str:
    level = "##" if len(cmd) <= 1 else "###"
    text = f"{level} `{' '.join(('omega0',) + cmd)}`\n\n"
    if summary:
        text += summary.strip() + ("" if summary.strip().endswith(".") else ".") + "\n\n"
    return text + "```text\n" + _help(parser) + "```\n"


def sections(parser: argparse.ArgumentParser | None = None) -> list[tuple[str, str]]:
    """(command, markdown) for `omega0` itself and then every group and subcommand."""
    parser = parser or build_parser()
    out = [("omega0", _section((), parser, ""))]
    for cmd, sub, summary in walk(parser):
        out.append((" ".join(("omega0",) + cmd), _section(cmd, sub, summary)))
    return out


def render(parser: argparse.ArgumentParser | None = None) -> str:
    return HEADER + "".join("\n" + md for _, md in sections(parser))


def _split(text: str) -> tuple[str, dict[str, str]]:
    """The page's header and its sections by command, as render() lays them out."""
    header, found, current, lines = [], {}, None, []
    for line in text.splitlines(keepends=True):
        m = HEADING.match(line.rstrip("\n"))
        if m:
            if current is not None:
                found[current] = "".join(lines).strip("\n")
            current, lines = m.group(2), [line]
        elif current is None:
            header.append(line)
        else:
            lines.append(line)
    if current is not None:
        found[current] = "".join(lines).strip("\n")
    return "".join(header), found


def first_difference(expected: str, actual: str) -> str | None:
    """The first command whose section differs between the two pages (or 'header'); None if they are equal."""
    if expected == actual:
        return None
    exp_header, exp = _split(expected)
    act_header, act = _split(actual)
    for cmd, md in exp.items():
        if act.get(cmd) != md:
            return cmd
    for cmd in act:
        if cmd not in exp:
            return cmd  # a command the page has and the parsers no longer do
    if list(exp) != list(act):
        return next(e for e, a in zip(exp, act, strict=True) if e != a)
    return "header"


def check(path: Path = OUT, parser: argparse.ArgumentParser | None = None) -> tuple[bool, str]:
    expected = render(parser)
    if not path.exists():
        return False, f"{path} is missing: run `{REGENERATE}`"
    where = first_difference(expected, path.read_text(encoding="utf-8"))
    if where is None:
        return True, f"{path} is up to date"
    what = "the page's header" if where == "header" else f"`{where}`"
    return False, (f"{path} is out of date: {what} differs from its parser's --help; "
                   f"run `{REGENERATE}` and commit docs/cli.md")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="compare with the file on disk; exit 1 if it differs")
    ap.add_argument("--out", type=Path, default=OUT, help=f"the page (default {OUT.relative_to(ROOT)})")
    args = ap.parse_args(argv)
    if args.check:
        ok, message = check(args.out)
        print(message, file=sys.stdout if ok else sys.stderr)
        return 0 if ok else 1
    text = render()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(f"wrote {args.out} ({len(sections())} commands)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
