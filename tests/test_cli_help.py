"""Help hygiene: every sub-command's --help follows one style (omnibench/cli/_style.py), and every
concept has one option name across commands, and no other spelling parses."""

import argparse
import re

import pytest

from omnibench.cli import build_parser, main
from omnibench.cli._style import HelpFormatter


def _walk(parser, path=()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, path + (name,))


PARSERS = dict(_walk(build_parser()))
COMMANDS = [p for p in PARSERS if p]


def _visible_options(parser):
    return [a for a in parser._actions if a.option_strings and a.help is not argparse.SUPPRESS]


def _expanded_help(parser, action) -> str:
    formatter = parser._get_formatter()
    return formatter._expand_help(action)


def test_top_level_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for path in COMMANDS:
        if len(path) == 1:
            assert path[0] in text
    assert "--version" in text


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_help_runs_and_has_one_style(path, capsys):
    with pytest.raises(SystemExit) as e:
        main([*path, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: omnibench " + " ".join(path))
    assert "%%" not in text and "%(" not in text
    assert "(default: None)" not in text and "(default: False)" not in text
    parser = PARSERS[path]
    assert parser.formatter_class is HelpFormatter
    for a in _visible_options(parser):
        name = "/".join(a.option_strings)
        assert a.help and a.help.strip(), f"omnibench {' '.join(path)} {name} has no help"
        text = _expanded_help(parser, a)
        assert len(re.findall(r"\(default", text)) <= 1, f"{name}: default shown twice: {text!r}"
        if "(default:" in text:
            assert "default" not in text.split("(default:")[0].lower(), f"{name}: default shown twice: {text!r}"
        if a.required:
            assert "(required)" in text or "required" in text, f"{name} is required but not marked: {text!r}"
    for a in parser._actions:
        if not a.option_strings and a.help is not argparse.SUPPRESS and not isinstance(a, argparse._SubParsersAction):
            assert a.help, f"omnibench {' '.join(path)}: positional {a.dest} has no help"


def test_one_visible_name_per_concept():
    visible = {p: {s for a in _visible_options(parser) for s in a.option_strings} for p, parser in PARSERS.items()}
    for path, names in visible.items():
        # one name per concept: --workers, --max-range/--min-range, figures --figures, --model-size
        assert not names & {"--num-workers", "--max-depth", "--min-depth"}, path
        if path and path[0] in ("train", "bench", "export", "complexity"):
            assert "--preset" not in names and "--sweep-preset" not in names, path
        if path == ("figures",):
            assert "--groups" not in names
    for path, option in ((("inspect",), "--data"), (("verify",), "--data"), (("scenes", "list"), "--scenes"),
                         (("scenes", "export"), "--scenes")):
        assert option in visible[path]
        assert all(a.help is argparse.SUPPRESS for a in PARSERS[path]._actions if not a.option_strings
                   and a.dest != "help")


LONG_COMMANDS = [("render",), ("eval",), ("figures",), ("train",), ("demo",), ("bench",), ("bench", "run"),
                 ("bench", "import-trtexec"), ("verify",), ("infer",), ("convert",), ("export",), ("scenes", "list"),
                 ("scenes", "export"), ("doctor",)]


@pytest.mark.parametrize("path", LONG_COMMANDS, ids=" ".join)
def test_long_commands_have_quiet_and_no_progress(path):
    names = {s for a in _visible_options(PARSERS[path]) for s in a.option_strings}
    assert {"-q", "--quiet"} <= names, path
    if path != ("doctor",):
        assert "--no-progress" in names, path


def test_short_commands_have_quiet():
    for path in (("inspect",), ("tables",)):
        assert "--quiet" in {s for a in _visible_options(PARSERS[path]) for s in a.option_strings}


@pytest.mark.parametrize("path", [("eval",), ("verify",), ("tables",), ("render",), ("doctor",), ("inspect",),
                                  ("complexity",), ("scenes", "list")], ids=" ".join)
def test_json_flag(path):
    assert "--json" in {s for a in _visible_options(PARSERS[path]) for s in a.option_strings}


@pytest.mark.parametrize("argv,other", [
    (["train", "--data", "d", "--out", "o", "--num-workers", "3"], "--num-workers"),
    (["train", "--data", "d", "--out", "o", "--preset", "small"], "--preset"),
    (["bench", "--preset=base"], "--preset"),
    (["bench", "run", "--preset", "base"], "--preset"),
    (["export", "--model-size", "tiny", "--preset", "tiny", "--onnx", "x.onnx"], "--preset"),
    (["complexity", "--sweep-preset", "small"], "--sweep-preset"),
    (["eval", "--max-depth", "10"], "--max-depth"),
    (["eval", "--min-depth", "0.5"], "--min-depth"),
    (["figures", "--data", "d", "--out", "o", "--method", "sgbm", "--groups", "2"], "--groups"),
    (["verify", "ds"], "ds"),
    (["inspect", "ds"], "ds"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else v)
def test_only_the_listed_spelling_parses(argv, other, capsys):
    # each option has the one name its help lists (the dataset is --data DIR); another spelling is an
    # argparse error naming it (exit 2)
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments" in err and other in err.split("unrecognized arguments")[1]


def test_version_names_package(capsys):
    import omnibench

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.startswith(f"omnibench {omnibench.__version__}")


def test_formatter_applies_to_options_added_later():
    """A parser built the way another module would add one gets the same rules with no extra work."""
    from omnibench.cli._style import Parser

    p = Parser(prog="x", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--a", type=int, default=3, help="an option")
    p.add_argument("--b", type=int, default=4, help="an option (default 4)")
    p.add_argument("--c", default=None, help="no default")
    p.add_argument("--d", required=True, help="must be given")
    text = p.format_help()
    assert "(default: 3)" in text and "(default 4)" in text and "(default: 4)" not in text
    assert "None" not in text and "must be given (required)" in text


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_quiet_help_names_only_options_that_exist(path):
    """A -q help that says it implies another option is only on a command that has that option."""
    parser = PARSERS[path]
    options = {s for a in parser._actions for s in a.option_strings}
    for action in parser._actions:
        if "--quiet" in action.option_strings:
            for named in re.findall(r"--[a-z][a-z-]*", _expanded_help(parser, action)):
                assert named in options, f"{' '.join(path)}: -q help names {named}, which it does not have"
