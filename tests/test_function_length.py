"""No function or method in omnibench/ is longer than 80 lines: a longer one is split into named
steps. Read from the source with ``ast`` (decorators and docstring included in the length)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "omnibench"
MAX_LINES = 80


def long_functions(root: Path = PACKAGE, limit: int = MAX_LINES) -> list[tuple[str, str, int]]:
    """``(path relative to the package's parent, qualified name, lines)`` of every function or method
    under ``root`` longer than ``limit`` lines, nested functions included (each counted on its own
    and inside its parent)."""
    out = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))

        def visit(node, prefix: str) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    first = min([child.lineno] + [d.lineno for d in child.decorator_list])
                    n = child.end_lineno - first + 1
                    if n > limit:
                        out.append((str(path.relative_to(root.parent)), prefix + child.name, n))
                    visit(child, prefix + child.name + ".")
                elif isinstance(child, ast.ClassDef):
                    visit(child, prefix + child.name + ".")
                else:
                    visit(child, prefix)

        visit(tree, "")
    return out


def test_long_functions_finds_a_planted_one(tmp_path):
    """Independent of the package: 80 lines pass, 81 fail, methods and nested functions are named."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    body = lambda n, indent: "".join(f"{indent}x{i} = {i}\n" for i in range(n))   # noqa: E731
    (pkg / "a.py").write_text(
        "def fits():\n" + body(MAX_LINES - 1, "    ")                      # 80 lines
        + "\n\nclass C:\n    def too_long(self):\n" + body(MAX_LINES, "        ")   # 81 lines
        + "\n\ndef outer():\n    def inner():\n" + body(MAX_LINES, "        "))     # 82 and 81 lines
    assert long_functions(pkg) == [("pkg/a.py", "C.too_long", MAX_LINES + 1),
                                   ("pkg/a.py", "outer", MAX_LINES + 2),
                                   ("pkg/a.py", "outer.inner", MAX_LINES + 1)]


def test_no_function_is_longer_than_80_lines():
    found = long_functions()
    assert not found, (f"{len(found)} function(s) longer than {MAX_LINES} lines; split each into named steps:\n"
                       + "\n".join(f"  {p}: {name} ({n} lines)" for p, name, n in found))
