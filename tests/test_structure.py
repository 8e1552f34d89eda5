"""The shape of the package, checked: the layer contract (.importlinter, run by `make lint` too) holds and
fails on a planted upward import, a planted cycle or a library import of a command module; every
function-level import says why it is not at the top of its module; no module is over 500 lines and no
function over 60 (ruff has no rule for these; its complexity and statement limits are in pyproject.toml)."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src"
LAZY = "# lazy:"  # the reason a function-level import gives, on its line or the comment line just above
# Files the checks below pass over for now, and why.
NOT_YET = {"data/validate.py": "changed on another branch at the moment; its lazy imports and its three long "
                               "functions are dealt with there"}
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 60  # from the `def` line to the last line of the body, docstring included
LONG_MODULES_NOT_YET = {"data/validate.py": NOT_YET["data/validate.py"],
                        "data/format.py": "next to validate.py and meta*.py, which another branch is changing "
                                          "now: split it once that has landed, to spare a conflicting move"}


def _lint_imports(src: Path, cwd: Path) -> subprocess.CompletedProcess:
    code = "import sys; from importlinter.cli import lint_imports; sys.exit(lint_imports(no_cache=True, no_logo=True))"
    env = {**os.environ, "PYTHONPATH": str(src)}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_layer_contract_holds():
    res = _lint_imports(SRC, REPO)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 broken" in res.stdout


PLANTS = {
    "upward": ("data/keys.py", "from omega0.training import trainer",
               "omega0.data is not allowed to import omega0.training"),
    "sim knows a policy": ("sim/scene.py", "from omega0.models import Omega0Policy",
                           "omega0.sim is not allowed to import omega0.models"),
    "cycle": ("models/dit.py", "from omega0.models import policy", "No cycles are allowed in omega0.models"),
    "library imports a command": ("training/trainer.py", "from omega0.training import cli",
                                  "Illegal imports of protected package omega0.training.cli"),
}


@pytest.mark.parametrize("plant", sorted(PLANTS))
def test_layer_contract_fails_on_a_planted_import(tmp_path, plant):
    """A copy of the package with one import that breaks a rule: lint-imports exits 1 and names it."""
    path, line, message = PLANTS[plant]
    shutil.copytree(SRC / "omega0", tmp_path / "src" / "omega0", ignore=shutil.ignore_patterns("assets", "__pycache__"))
    shutil.copy(REPO / ".importlinter", tmp_path / ".importlinter")
    target = tmp_path / "src" / "omega0" / path
    target.write_text(target.read_text() + f"\n\ndef _planted():\n    {line}  # lazy: planted by a test\n")
    res = _lint_imports(tmp_path / "src", tmp_path)
    assert res.returncode == 1, res.stdout + res.stderr
    assert message in res.stdout, res.stdout


def function_level_imports(root: Path = SRC / "omega0") -> list[tuple[str, int, bool]]:
    """(file, line, has a reason) of every import statement inside a function. A reason is a `# lazy:`
    comment on the statement's lines, or on the line above a run of consecutive imports (it covers the run)."""
    found: dict[tuple[str, int], bool] = {}
    for f in sorted(root.rglob("*.py")):
        lines = f.read_text().splitlines()
        for fn in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for block in ast.walk(fn):
                for field in ("body", "orelse", "finalbody"):
                    stmts = getattr(block, field, None)
                    if not isinstance(stmts, list):
                        continue
                    run_reason = False
                    for prev, node in zip([None, *stmts], stmts, strict=False):
                        if not isinstance(node, ast.Import | ast.ImportFrom):
                            continue
                        if not isinstance(prev, ast.Import | ast.ImportFrom):
                            run_reason = lines[node.lineno - 2].strip().startswith(LAZY)
                        own = any(LAZY in s for s in lines[node.lineno - 1: node.end_lineno])
                        above = lines[node.lineno - 2].strip().startswith(LAZY)
                        found[(str(f.relative_to(root)), node.lineno)] = own or above or run_reason
    return sorted((f, n, ok) for (f, n), ok in found.items())


@pytest.mark.slow
def test_every_function_level_import_gives_its_reason():
    found = function_level_imports()
    missing = [f"{f}:{n}" for f, n, ok in found if not ok and f not in NOT_YET]
    print(f"{len(found)} function-level imports in {len({f for f, _, _ in found})} files")
    assert not missing, (f"{len(missing)} function-level imports without a `{LAZY} why` comment (move them to the "
                         f"top of the module, or say why they cannot be there): {missing[:20]}")


def test_no_module_over_500_lines_and_no_function_over_60():
    root = SRC / "omega0"
    long_modules, long_functions = [], []
    for f in sorted(root.rglob("*.py")):
        rel = str(f.relative_to(root))
        text = f.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES and rel not in LONG_MODULES_NOT_YET:
            long_modules.append(f"{rel} ({len(text.splitlines())})")
        if rel in NOT_YET:
            continue
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long_functions.append(f"{rel}:{node.lineno} {node.name} ({n})")
    assert not long_modules, f"modules over {MAX_MODULE_LINES} lines (split them by concern): {long_modules}"
    assert not long_functions, f"functions over {MAX_FUNCTION_LINES} lines (cut them into named steps): " \
                               f"{long_functions}"
