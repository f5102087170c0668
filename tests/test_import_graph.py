"""No omnibench module imports one that imports it back, and fs/ imports nothing outside itself but
omnibench.errors (docs/design.md §2), counting imports inside functions too: the graph is read from
the source with ``ast``, not from what ran."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "omnibench"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """omnibench modules that ``path`` imports anywhere in its body (module level, functions, classes)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name in known)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                target = f"{base}.{a.name}"
                if target in known:  # from PKG import submodule
                    out.add(target)
                elif base in known:  # from MODULE import name
                    out.add(base)
    out.discard(name)
    return out


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {name: _imports(name, path, known) for name, path in mods.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            advanced = False
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    advanced = True
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_cycle_finder_finds_a_planted_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_graph_sees_imports_inside_functions():
    # the relation the reader must catch: a lazy import inside a function body
    assert "omnibench.scenes.procedural" in import_graph()["omnibench.scenes.demo_source"]


def test_no_import_cycles():
    found = cycles(import_graph())
    if found:
        pytest.fail("import cycles (a module imports one that imports it back):\n" +
                    "\n".join(" <-> ".join(c) for c in found))


def leaf_violations(graph: dict[str, set[str]], package: str, allowed: set[str]) -> list[str]:
    """``module -> import`` for each import of a module of ``package`` that is neither in ``package``
    nor in ``allowed``."""
    inside = lambda m: m == package or m.startswith(package + ".")  # noqa: E731
    return sorted(f"{m} -> {t}" for m, targets in graph.items() if inside(m)
                  for t in targets if not inside(t) and t not in allowed)


def test_leaf_finder_finds_a_planted_import():
    graph = {"p.fs.a": {"p.fs.b", "p.errors"}, "p.fs.b": {"p.data.manifest"}, "p.data.manifest": {"p.fs.a"}}
    assert leaf_violations(graph, "p.fs", {"p.errors"}) == ["p.fs.b -> p.data.manifest"]
    assert leaf_violations(graph, "p.fs", {"p.errors", "p.data.manifest"}) == []


def test_fs_is_a_leaf():
    # the file-system guards know no format: callers name the files (docs/design.md §2)
    found = leaf_violations(import_graph(), "omnibench.fs", {"omnibench.errors"})
    assert not found, "omnibench.fs imports outside fs/ and errors:\n" + "\n".join(found)


def importers(graph: dict[str, set[str]], package: str) -> set[str]:
    """Modules outside ``package`` that import a module of it."""
    inside = lambda m: m == package or m.startswith(package + ".")  # noqa: E731
    return {m for m, targets in graph.items() if not inside(m) and any(inside(t) for t in targets)}


def test_layers_named_in_the_package_docstrings():
    # generate/__init__.py and workflows/__init__.py say who imports them; keep that true
    graph = import_graph()
    assert not {m for m in importers(graph, "omnibench.generate") if m.startswith("omnibench.data")}
    assert importers(graph, "omnibench.workflows") <= {m for m in graph if m.startswith("omnibench.cli.")}


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen: set[str] = set()
    todo = [start]
    while todo:
        for w in graph[todo.pop()] - seen:
            seen.add(w)
            todo.append(w)
    return seen


def test_reachable_follows_chains():
    assert _reachable({"a": {"b"}, "b": {"c"}, "c": set(), "d": {"a"}}, "a") == {"b", "c"}


def test_the_scoring_loop_does_not_import_the_report_layer():
    # the harness records which paper set a dataset is from eval.paper_data, which the tables read too
    graph = import_graph()
    reached = _reachable(graph, "omnibench.eval.runner")
    assert "omnibench.eval.harness" in reached and "omnibench.eval.paper_data" in reached
    assert "omnibench.eval.tables" not in reached, "omnibench.eval.runner/harness import omnibench.eval.tables"


DESIGN = Path(__file__).resolve().parent.parent / "docs" / "design.md"


def documented_layers(text: str) -> list[str]:
    """The modules and packages of docs/design.md §2's layout block, top (imports the others) first:
    ``omnibench/eval/`` -> ``omnibench.eval``, ``omnibench/errors.py, provenance.py`` -> two entries."""
    sec = text[text.index("## 2. Layout"):text.index("## 3.")]
    block = sec.split("```")[1]
    layers = []
    for line in block.splitlines():
        head = re.match(r"(omnibench/[^\s,]+(?:,\s*\w+\.py)*)", line)
        if not head:
            continue
        parts = [p.strip() for p in head.group(1).split(",")]
        for p in parts:
            p = p if p.startswith("omnibench/") else "omnibench/" + p
            layers.append(p.rstrip("/").removesuffix(".py").replace("/", "."))
    return layers


def upward_imports(graph: dict[str, set[str]], layers: list[str]) -> list[str]:
    """``module -> import`` for each import that points up the documented order, and each module the
    order does not place. The package root (the version, and ``OmnibenchError`` for ``omnibench.X``
    users) sits just above ``omnibench.errors``; ``omnibench.__main__`` counts as the CLI."""
    rank: dict[str, float] = {name: i for i, name in enumerate(layers)}
    rank["omnibench"] = rank.get("omnibench.errors", len(layers)) - 0.5

    def layer(mod: str) -> str | None:
        if mod == "omnibench.__main__":
            return "omnibench.cli"
        parts = mod.split(".")
        for k in range(len(parts), 0, -1):
            if ".".join(parts[:k]) in rank:
                return ".".join(parts[:k])
        return None

    out = []
    for m, targets in graph.items():
        lm = layer(m)
        if lm is None or (lm == "omnibench" and m != "omnibench"):
            out.append(f"{m}: not placed in docs/design.md §2")
            continue
        for t in targets:
            lt = layer(t)
            if lt is not None and lt != lm and rank[lt] < rank[lm]:
                out.append(f"{m} -> {t}")
    return sorted(out)


def test_layer_checker_finds_a_planted_upward_import():
    layers = ["p.cli", "p.eval", "p.geometry", "p.errors"]
    graph = {"p.eval.a": {"p.geometry.b", "p.errors"}, "p.geometry.b": {"p.eval.a"}, "p.cli.x": {"p.eval.a"},
             "p.stray": set()}
    layers = [name.replace("p.", "omnibench.") for name in layers]
    graph = {k.replace("p.", "omnibench."): {t.replace("p.", "omnibench.") for t in v} for k, v in graph.items()}
    assert upward_imports(graph, layers) == ["omnibench.geometry.b -> omnibench.eval.a",
                                             "omnibench.stray: not placed in docs/design.md §2"]


def test_documented_layers_are_read_from_design_md():
    layers = documented_layers(DESIGN.read_text())
    assert layers[0] == "omnibench.cli" and "omnibench.errors" in layers and "omnibench.provenance" in layers
    assert layers.index("omnibench.eval") < layers.index("omnibench.geometry")


def test_no_import_points_up_the_documented_layers():
    found = upward_imports(import_graph(), documented_layers(DESIGN.read_text()))
    assert not found, "imports that point up docs/design.md §2's order (or modules it does not place):\n" + \
        "\n".join(found)
