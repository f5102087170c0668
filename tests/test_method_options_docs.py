"""The baseline docs and the adapters' messages name only settings and flags that exist.

Cross-checked against what the code declares: the ``--option`` keys of each method
(the ``options`` each method's registry entry declares) and the flags of the real ``omnibench`` parser.
"""

from __future__ import annotations

import ast
import re
import shlex
from pathlib import Path

import pytest

from omnibench.methods.registry import METHODS, available_methods, check_method_options

#: method -> {key: OptionType}, as the registry entries declare them (built-ins; plugins alike)
METHOD_OPTIONS = {m: dict(METHODS.get(m).options or {}) for m in available_methods()}

ROOT = Path(__file__).resolve().parents[1]
BASELINE_DOCS = [ROOT / "docs" / "baselines.md", ROOT / "baselines" / "README.md"]
#: docs whose ``--option KEY=...`` examples name built-in methods
OPTION_DOCS = BASELINE_DOCS + [ROOT / "README.md", ROOT / "docs" / "eval.md", ROOT / "docs" / "robustness.md"]

#: flags in the adapters' messages that belong to other programs
FOREIGN_FLAGS = {"--index-url": "pip", "--no-deps": "pip", "--filter": "git clone",
                 "--ocam-path": "OmniStereo's own scripts"}


def _parser_flags() -> tuple[set[str], set[str]]:
    """(flags of ``omnibench eval``, flags of every omnibench command)."""
    import argparse

    from omnibench.cli import build_parser

    every: set[str] = set()
    eval_flags: set[str] = set()

    def walk(p: argparse.ArgumentParser, path: tuple[str, ...]) -> None:
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sub in a.choices.items():
                    walk(sub, path + (name,))
            else:
                every.update(a.option_strings)
                if path == ("eval",):
                    eval_flags.update(a.option_strings)

    walk(build_parser(), ())
    return eval_flags, every


def _options_table() -> list[tuple[str, str, str]]:
    """(method, key, values) rows of docs/baselines.md's settings table."""
    text = (ROOT / "docs" / "baselines.md").read_text()
    section = text.split("## Method settings: `--option KEY=VALUE`", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
        if len(cells) == 5 and cells[0].startswith("`"):
            rows.append((cells[0].strip("`"), cells[1].strip("`"), cells[2]))
    return rows


def test_the_settings_table_lists_exactly_the_declared_keys():
    rows = _options_table()
    documented = {(m, k) for m, k, _ in rows}
    declared = {(m, k) for m, keys in METHOD_OPTIONS.items() for k in keys}
    assert documented == declared, (f"undocumented: {sorted(declared - documented)}; "
                                    f"documented but not declared: {sorted(documented - declared)}")
    assert len(rows) == len(documented)  # each once
    for method, key, values in rows:
        t = METHOD_OPTIONS[method][key]
        if t.kind == "choice":
            assert all(f"`{c}`" in values for c in t.choices), (method, key, values)
        else:
            assert values.startswith(t.kind), (method, key, values, t.kind)


def _commands(path: Path) -> list[str]:
    """``omnibench ...`` command lines of a doc: fenced lines (``\\`` continuations joined, comments
    dropped) and inline code spans."""
    text = path.read_text()
    out = []
    for block in re.findall(r"```(?:bash|console)?\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #", 1)[0].strip()
            if line.startswith("omnibench "):
                out.append(line)
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    # prose mentions with a placeholder method (``--method NAME``) name no real command
    out += [c for c in re.findall(r"`([^`\n]+)`", prose) if c.startswith("omnibench ") and "..." not in c
            and not re.search(r"--method\s+[A-Z]+\b", c)]
    return out


@pytest.mark.parametrize("doc", BASELINE_DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_command_in_the_baseline_docs_parses_and_its_options_exist(doc):
    from omnibench.cli import build_parser
    from omnibench.cli.eval import method_options

    cmds = _commands(doc)
    assert cmds
    for cmd in cmds:
        args = build_parser().parse_args(shlex.split(cmd)[1:])
        if args.command != "eval":
            continue
        options = method_options(args)
        for m in args.method:
            check_method_options(m, options, args.method)  # an unknown or ill-typed key raises
        given = {k for k in options if options[k] is not None}
        extra = given - {"fusion", "align", "splat", "checkpoint", "weights", "repo", "pred_dir", "device", "threads"}
        assert all(any(k in METHOD_OPTIONS.get(m, {}) for m in args.method) for k in extra), cmd


@pytest.mark.parametrize("doc", OPTION_DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_option_key_named_in_the_docs_is_declared(doc):
    """``--option KEY=...``: KEY is declared by a ``--method`` of the same line, else by some built-in method."""
    declared_anywhere = {k for keys in METHOD_OPTIONS.values() for k in keys}
    for line in doc.read_text().splitlines():
        methods = [m for m in re.findall(r"--method\s+([a-z_]+)", line) if m in METHOD_OPTIONS]
        # KEY: the placeholder; fusion/splat/align: named by the docs as refused (evaluation settings)
        for key in set(re.findall(r"--option\s+([A-Za-z0-9_-]+)=", line)) - {"KEY", "fusion", "splat", "align"}:
            if methods:
                assert any(key in METHOD_OPTIONS[m] for m in methods), f"{doc.name}: {key} not a setting of {methods}"
            else:
                assert key in declared_anywhere, f"{doc.name}: --option {key} is no method's setting: {line.strip()}"


@pytest.mark.parametrize("doc", BASELINE_DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_flag_in_the_baseline_docs_exists(doc):
    """A code span that is a flag (``--align median``) names a flag of ``omnibench eval`` or of the
    script the doc runs (scripts/check_baselines.py)."""
    eval_flags, _ = _parser_flags()
    script = (ROOT / "scripts" / "check_baselines.py").read_text()
    script_flags = set(re.findall(r"add_argument\(\"(--[a-z0-9-]+)\"", script))
    assert script_flags
    spans = re.findall(r"`(--[a-z][a-z0-9-]*)[^`]*`", re.sub(r"```.*?```", "", doc.read_text(), flags=re.S))
    assert spans
    unknown = sorted(set(spans) - eval_flags - script_flags)
    assert not unknown, f"{doc.name} names flags no command has: {unknown}"


def test_adapter_messages_name_only_real_flags():
    """Every ``--flag`` in the method adapters' strings (messages, docstrings) is an omnibench flag or
    another program's (:data:`FOREIGN_FLAGS`)."""
    _, every = _parser_flags()
    bad = []
    for path in sorted((ROOT / "omnibench" / "methods").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                for flag in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", node.value):
                    if flag not in every and flag not in FOREIGN_FLAGS:
                        bad.append(f"{path.name}: {flag}")
    assert not bad, bad


def test_eval_device_default_is_what_the_code_does(monkeypatch):
    """``--device`` left out: CUDA when torch sees a GPU, else the CPU, for fastvidar as for the baselines."""
    import torch

    from omnibench.cli import build_parser
    from omnibench.methods import fastvidar

    p = build_parser()
    eval_parser = next(a for a in p._actions if hasattr(a, "choices") and a.choices and "eval" in a.choices)
    device = next(a for a in eval_parser.choices["eval"]._actions if "--device" in a.option_strings)
    assert device.default is None and "CUDA when torch sees a GPU, else CPU" in device.help
    seen = []
    monkeypatch.setattr(fastvidar, "FastViDARMethod", lambda checkpoint, device, **kw: seen.append(device))
    for has_cuda, expected in ((True, "cuda"), (False, "cpu")):
        monkeypatch.setattr(torch.cuda, "is_available", lambda: has_cuda)
        fastvidar.build_fastvidar(checkpoint="run")
        assert seen[-1] == expected
