"""Every name has one home (docs/design.md §2): no module replaces itself in ``sys.modules``, no
module-level ``__getattr__`` serves names (except the lazy name tables of package ``__init__``s,
which list only names their own submodules define), and the CLI adds no hidden spellings by writing
into argparse's private tables. Read from the source with ``ast``, not from what ran."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "omnibench"

#: argparse's private lookup tables; writing into them adds names the help does not list
ARGPARSE_TABLES = {"_option_string_actions", "_actions", "_registries", "_defaults", "_action_groups",
                   "_mutually_exclusive_groups", "_group_actions", "_name_parser_map", "_choices_actions"}
_MUTATORS = {"__setitem__", "update", "setdefault", "append", "extend", "insert", "pop", "remove", "clear"}
_ADDERS = {"__setitem__", "update", "setdefault"}
#: modules that put a third-party checkout's packages into sys.modules (never an omnibench name):
#: lightstereo registers an OpenStereo checkout's folders as namespace packages
LOADS_THIRD_PARTY = {"omnibench.methods.lightstereo"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@functools.lru_cache(maxsize=None)
def _sources() -> dict[str, tuple[Path, ast.Module]]:
    return {_module_name(p): (p, ast.parse(p.read_text(encoding="utf-8"), filename=str(p)))
            for p in sorted(PACKAGE.rglob("*.py"))}


def _is_sys_modules(node: ast.AST) -> bool:
    return (isinstance(node, ast.Attribute) and node.attr == "modules" and isinstance(node.value, ast.Name)
            and node.value.id == "sys")


def _written(tree: ast.AST, mutators=_MUTATORS, deletes: bool = True):
    """(node, the expression written into, the subscript key or None) for every subscript store,
    attribute store, ``del`` (with ``deletes``) and call of a method in ``mutators`` in ``tree``."""
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
            targets = [node.target]
        elif isinstance(node, ast.Delete) and deletes:
            targets = node.targets
        for t in targets:
            for sub in ast.walk(t):
                if isinstance(sub, ast.Subscript) and isinstance(sub.ctx, (ast.Store, ast.Del)):
                    yield node, sub.value, sub.slice
                elif isinstance(sub, ast.Attribute) and isinstance(sub.ctx, (ast.Store, ast.Del)):
                    yield node, sub, None
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in mutators:
            yield node, node.func.value, (node.args[0] if node.args else None)


def sys_modules_writes(tree: ast.AST) -> list[int]:
    """Lines that put a module into ``sys.modules`` (item assignment, ``setdefault``, ``update``);
    removing one (``pop``, ``del``) is not counted."""
    return sorted({node.lineno for node, into, _ in _written(tree, _ADDERS, deletes=False) if _is_sys_modules(into)})


def own_name_into_sys_modules(tree: ast.AST) -> list[int]:
    """Lines that put a module into ``sys.modules`` under ``__name__`` or a literal omnibench name."""
    def own(key) -> bool:
        return key is None or any((isinstance(n, ast.Name) and n.id == "__name__")
                                  or (isinstance(n, ast.Constant) and "omnibench" in str(n.value))
                                  for n in ast.walk(key))
    return sorted({node.lineno for node, into, key in _written(tree, _ADDERS, deletes=False)
                   if _is_sys_modules(into) and own(key)})


def argparse_table_writes(tree: ast.AST) -> list[int]:
    """Lines that write into (or rebind) one of argparse's private tables."""
    out = set()
    for node, into, _ in _written(tree):
        attr = into if isinstance(into, ast.Attribute) else None
        if attr is not None and attr.attr in ARGPARSE_TABLES:
            out.add(node.lineno)
    return sorted(out)


def _module_level(tree: ast.Module):
    """Statements at module level, descending into ``if``/``try``/``with`` but not into defs or classes."""
    todo = list(tree.body)
    while todo:
        node = todo.pop(0)
        yield node
        if isinstance(node, (ast.If, ast.Try, ast.With, ast.For, ast.While)):
            for field in ("body", "orelse", "finalbody", "handlers"):
                todo.extend(getattr(node, field, []) or [])
        elif isinstance(node, ast.ExceptHandler):
            todo.extend(node.body)


def _defines_getattr(tree: ast.Module) -> bool:
    for node in _module_level(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == "__getattr__":
            return True
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__getattr__"
                                                for t in node.targets):
            return True
    return False


def _top_level_names(tree: ast.Module) -> set[str]:
    names: set[str] = set()
    for node in _module_level(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for t in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                names.update(n.id for n in ast.walk(t) if isinstance(n, ast.Name))
    return names


def getattr_problems(name: str, path: Path, tree: ast.Module, sources: dict) -> list[str]:
    """Why module ``name``'s module-level ``__getattr__`` (if any) is not allowed: it must be a package
    ``__init__`` whose ``_EXPORTS`` literal maps each name to a submodule of that package that defines
    the name itself (a class, function or assignment, not an import of it from elsewhere)."""
    if not _defines_getattr(tree):
        return []
    if path.name != "__init__.py":
        return [f"{name}: module-level __getattr__ outside a package __init__"]
    table = None
    for node in _module_level(tree):
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "_EXPORTS" for t in node.targets):
            table = node.value
    if not isinstance(table, ast.Dict):
        return [f"{name}: __getattr__ without an _EXPORTS dict literal"]
    out = []
    for k, v in zip(table.keys, table.values):
        if not (isinstance(k, ast.Constant) and isinstance(v, ast.Constant)):
            out.append(f"{name}: _EXPORTS entries must be string literals")
            continue
        target = v.value
        if not target.startswith(name + "."):
            out.append(f"{name}.{k.value}: served from {target}, outside the package")
        elif target not in sources:
            out.append(f"{name}.{k.value}: {target} does not exist")
        elif k.value not in _top_level_names(sources[target][1]):
            out.append(f"{name}.{k.value}: not defined in {target} (re-exported from elsewhere)")
    return out


# ----------------------------------------------------------------------- the checkers catch plants

def test_checkers_find_planted_compat_code(tmp_path):
    alias = ast.parse("import sys\nfrom a import b as _m\nsys.modules[__name__] = _m\n")
    assert sys_modules_writes(alias) == [3]
    assert sys_modules_writes(ast.parse("import sys\nsys.modules.setdefault('x', 1)\n")) == [2]
    assert sys_modules_writes(ast.parse("import sys\nm = sys.modules.get('x')\nsys.modules.pop('x')\n")) == []
    assert own_name_into_sys_modules(alias) == [3]
    assert own_name_into_sys_modules(ast.parse("import sys\nsys.modules['omnibench.eval.old'] = 1\n")) == [2]
    assert own_name_into_sys_modules(ast.parse("import sys\nsys.modules[name] = 1\n")) == []
    hidden = ast.parse("def f(p, a):\n    p._option_string_actions['--old'] = a\n"
                       "def g(p):\n    p._actions.append(1)\n"
                       "def h(p):\n    for a in p._actions:\n        a.required = False\n")
    assert argparse_table_writes(hidden) == [2, 4]
    pkg = tmp_path / "__init__.py"
    lazy = ast.parse("_EXPORTS = {'f': 'p.mod', 'g': 'p.mod', 'h': 'q.other'}\n"
                     "def __getattr__(name):\n    return 1\n")
    sources = {"p.mod": (tmp_path / "mod.py", ast.parse("from q.other import g\ndef f():\n    pass\n"))}
    assert getattr_problems("p", pkg, lazy, sources) == [
        "p.g: not defined in p.mod (re-exported from elsewhere)", "p.h: served from q.other, outside the package"]
    constant = ast.parse("def __getattr__(name):\n    if name == 'OLD':\n        return 1\n")
    assert getattr_problems("p.mod", tmp_path / "mod.py", constant, {}) == [
        "p.mod: module-level __getattr__ outside a package __init__"]
    assert getattr_problems("p.mod", tmp_path / "mod.py", ast.parse("class A:\n    def __getattr__(s, k):\n"
                                                                    "        return k\n"), {}) == []


# ----------------------------------------------------------------------- the package

def test_no_module_replaces_itself_in_sys_modules():
    sources = _sources()
    found = [f"{name}:{line}" for name, (_, tree) in sources.items() if name not in LOADS_THIRD_PARTY
             for line in sys_modules_writes(tree)]
    found += [f"{name}:{line}" for name in LOADS_THIRD_PARTY for line in own_name_into_sys_modules(sources[name][1])]
    assert not found, f"modules put into sys.modules: {found}"
    assert all(sys_modules_writes(sources[name][1]) for name in LOADS_THIRD_PARTY)  # the list is not stale


def test_module_getattr_only_serves_own_names():
    sources = _sources()
    found = [p for name, (path, tree) in sources.items() for p in getattr_problems(name, path, tree, sources)]
    assert not found, "\n".join(found)


def test_cli_writes_no_argparse_private_table():
    found = [f"{name}:{line}" for name, (_, tree) in _sources().items() if name.startswith("omnibench.cli")
             for line in argparse_table_writes(tree)]
    assert not found, f"writes into argparse's private tables: {found}"
