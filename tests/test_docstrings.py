"""The package's docstrings stay short: none over :data:`MAX_LINES` lines.

A docstring says what the thing is, its units, its equation and its behaviour; tuning history
and measurements belong in the docs (docs/design.md, the README's tables with their commands).
Every string statement counts: module, class and function docstrings and the attribute
docstrings after an assignment.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 40


def long_docstrings(package: Path, max_lines: int = MAX_LINES) -> list[str]:
    """``path:line name (N lines)`` of every string statement spanning more than ``max_lines``
    source lines (its opening and closing quotes' lines included)."""
    found = []
    for path in sorted(package.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        owners = {id(node.body[0]): getattr(node, "name", "<module>")
                  for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef,
                                       ast.AsyncFunctionDef)) and node.body}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
                    and isinstance(node.value.value, str)):
                lines = node.end_lineno - node.lineno + 1
                if lines > max_lines:
                    name = owners.get(id(node), "attribute docstring")
                    found.append(f"{path.relative_to(package.parent)}:{node.lineno} {name} "
                                 f"({lines} lines)")
    return found


def test_no_docstring_over_the_limit():
    found = long_docstrings(ROOT / "hidyn")
    assert not found, f"docstrings over {MAX_LINES} lines:\n" + "\n".join(found)


def test_the_walk_sees_every_kind_of_docstring(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    # MAX_LINES lines from the opening quotes on, the closing quotes on a line of their own
    body = "\n".join(f"line {i}" for i in range(MAX_LINES))
    (package / "m.py").write_text(
        f'"""{body}\n"""\n\n'
        f'class A:\n    """{body}\n    """\n\n'
        f'    def f(self):\n        """{body}\n        """\n\n'
        f'X = 1\n"""{body}\n"""\n\n'
        'def short():\n    """One line."""\n')
    found = long_docstrings(package)
    assert sorted(f.split(" ", 1)[1] for f in found) == [
        f"<module> ({MAX_LINES + 1} lines)", f"A ({MAX_LINES + 1} lines)",
        f"attribute docstring ({MAX_LINES + 1} lines)", f"f ({MAX_LINES + 1} lines)"], found
    assert long_docstrings(package, max_lines=MAX_LINES + 1) == []
